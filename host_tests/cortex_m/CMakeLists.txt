# Cross build of the generated components and the bare-metal harness into one ELF.
#
#   cmake -S host_tests/cortex_m -B build/target_m7_float \
#         -DCMAKE_TOOLCHAIN_FILE=host_tests/cortex_m/arm-none-eabi.cmake \
#         -DGEN_DIR=/path/to/generated -DSP_CPU=m7
#   cmake --build build/target_m7_float
#
# GEN_DIR     directory written by `python -m codegen generate --precision float|double`
# SP_CPU      m7 (Cortex-M7, fpv5-d16: float and double) or m4 (Cortex-M4, fpv4-sp-d16: float only)
# SP_RAM_SIZE RAM length for the linker script (default 512K, the STM32F765's); a larger value is
#             for emulation only (codegen/devtools/target/ uses it when the double build does not fit)
# SP_STACK_SIZE stack reserved at the top of RAM (default 8K)
#
# Outputs: sp_target.elf (+ .map), the object libraries sp_kf, sp_mpc, sp_plan, sp_harness with
# their .o, .su (-fstack-usage) and .ci (-fcallgraph-info=su) files in the build tree.
cmake_minimum_required(VERSION 3.16)
project(sp_target C)

if(NOT CMAKE_C_COMPILER_ID STREQUAL "GNU" OR NOT CMAKE_SYSTEM_NAME STREQUAL "Generic")
    message(FATAL_ERROR "configure with -DCMAKE_TOOLCHAIN_FILE=<repo>/host_tests/cortex_m/arm-none-eabi.cmake")
endif()

set(GEN_DIR "" CACHE PATH "directory of the generated C (sp_kf, sp_mpc, sp_plan)")
set(SP_CPU "m7" CACHE STRING "m7 or m4")
set(SP_FLASH_SIZE "2048K" CACHE STRING "flash length for the linker script")
set(SP_RAM_SIZE "512K" CACHE STRING "RAM length for the linker script")
set(SP_STACK_SIZE "8K" CACHE STRING "stack reserved at the top of RAM")

if(NOT GEN_DIR OR NOT EXISTS "${GEN_DIR}/sp_kf.c")
    message(FATAL_ERROR "GEN_DIR must name a directory of generated code (sp_kf.c, sp_mpc.c, sp_plan.c); got '${GEN_DIR}'")
endif()

# the precision of the generated code, from its header
file(STRINGS "${GEN_DIR}/sp_kf.h" _real_line REGEX "^typedef (float|double) sp_kf_real;")
if(_real_line MATCHES "double")
    set(SP_PRECISION double)
elseif(_real_line MATCHES "float")
    set(SP_PRECISION float)
else()
    message(FATAL_ERROR "cannot read the precision from ${GEN_DIR}/sp_kf.h")
endif()

if(SP_CPU STREQUAL "m7")
    set(CPU_FLAGS -mcpu=cortex-m7 -mthumb -mfpu=fpv5-d16 -mfloat-abi=hard)
elseif(SP_CPU STREQUAL "m4")
    if(SP_PRECISION STREQUAL "double")
        message(FATAL_ERROR "SP_CPU=m4 (fpv4-sp-d16, single precision FPU) takes float code only; GEN_DIR holds double")
    endif()
    set(CPU_FLAGS -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard)
else()
    message(FATAL_ERROR "SP_CPU must be m7 or m4, got '${SP_CPU}'")
endif()
message(STATUS "sp_target: ${SP_CPU}, ${SP_PRECISION}, RAM ${SP_RAM_SIZE}, stack ${SP_STACK_SIZE}")

# -std=c99 (ISO mode) already turns GCC's FP contraction off; -ffp-contract=off says so explicitly,
# so that the target rounds every operation like the host build (which has no FMA at -O2 generic).
set(C_FLAGS_STRICT
    -O2 -std=c99 -Wall -Wextra -Wconversion -Wdouble-promotion -Werror
    -ffunction-sections -fdata-sections -fstack-usage -fcallgraph-info=su
    -ffp-contract=off)

set(CMAKE_C_FLAGS "")
set(CMAKE_C_FLAGS_RELEASE "")
set(CMAKE_BUILD_TYPE "" CACHE STRING "" FORCE)

foreach(comp sp_kf sp_mpc sp_plan)
    add_library(${comp} OBJECT "${GEN_DIR}/${comp}.c")
    target_include_directories(${comp} PRIVATE "${GEN_DIR}")
    target_compile_options(${comp} PRIVATE ${CPU_FLAGS} ${C_FLAGS_STRICT})
endforeach()

add_library(sp_harness OBJECT emu_harness.c startup.c)
target_include_directories(sp_harness PRIVATE "${GEN_DIR}")
target_compile_options(sp_harness PRIVATE ${CPU_FLAGS} ${C_FLAGS_STRICT})

if(SP_RAM_SIZE STREQUAL "512K")
    set(SP_RAM_NOTE "the STM32F765's")
else()
    set(SP_RAM_NOTE "enlarged for emulation only: the image does not fit the STM32F765's 512 KB")
endif()
configure_file(stm32f765.ld.in "${CMAKE_CURRENT_BINARY_DIR}/sp_target.ld" @ONLY)

add_executable(sp_target
    $<TARGET_OBJECTS:sp_kf> $<TARGET_OBJECTS:sp_mpc> $<TARGET_OBJECTS:sp_plan> $<TARGET_OBJECTS:sp_harness>)
set_target_properties(sp_target PROPERTIES SUFFIX ".elf" LINKER_LANGUAGE C
    LINK_DEPENDS "${CMAKE_CURRENT_BINARY_DIR}/sp_target.ld")
target_link_options(sp_target PRIVATE ${CPU_FLAGS}
    -nostartfiles --specs=nano.specs
    "-T${CMAKE_CURRENT_BINARY_DIR}/sp_target.ld"
    -Wl,--gc-sections "-Wl,-Map=${CMAKE_CURRENT_BINARY_DIR}/sp_target.map" -Wl,--print-memory-usage)
# newlib's libm for expf/exp, libc (nano) for the memcpy/memset GCC may emit; no libnosys, no _sbrk
target_link_libraries(sp_target PRIVATE m c gcc)
