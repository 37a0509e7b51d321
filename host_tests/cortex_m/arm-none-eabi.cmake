# CMake toolchain file for bare-metal Arm Cortex-M with the GNU Arm Embedded toolchain
# (Debian: gcc-arm-none-eabi + libnewlib-arm-none-eabi).
#
#   cmake -S host_tests/cortex_m -B build \
#         -DCMAKE_TOOLCHAIN_FILE=host_tests/cortex_m/arm-none-eabi.cmake -DGEN_DIR=... -DSP_CPU=m7
#
# The CPU flags (-mcpu, -mfpu, -mfloat-abi) are set by the project (they select newlib's
# multilib), not here, so one toolchain file serves the Cortex-M7 and the Cortex-M4 builds.
# ARM_TOOLCHAIN_PREFIX can point at another installation (e.g. /opt/gcc-arm/bin/arm-none-eabi-).

set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR arm)

if(NOT DEFINED ARM_TOOLCHAIN_PREFIX)
    set(ARM_TOOLCHAIN_PREFIX "arm-none-eabi-")
endif()

set(CMAKE_C_COMPILER "${ARM_TOOLCHAIN_PREFIX}gcc")
set(CMAKE_ASM_COMPILER "${ARM_TOOLCHAIN_PREFIX}gcc")
set(CMAKE_AR "${ARM_TOOLCHAIN_PREFIX}ar" CACHE FILEPATH "archiver")
set(CMAKE_RANLIB "${ARM_TOOLCHAIN_PREFIX}ranlib" CACHE FILEPATH "ranlib")
set(CMAKE_OBJCOPY "${ARM_TOOLCHAIN_PREFIX}objcopy" CACHE FILEPATH "objcopy")
set(CMAKE_SIZE "${ARM_TOOLCHAIN_PREFIX}size" CACHE FILEPATH "size")
set(CMAKE_NM "${ARM_TOOLCHAIN_PREFIX}nm" CACHE FILEPATH "nm")

# No host executable can be linked without a linker script and startup code: CMake's compiler
# checks build a static library instead.
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)

# Never pick host headers or libraries; programs (cmake, python) come from the host.
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)

