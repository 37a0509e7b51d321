# Companion-computer build: the generated code (filter, MPC, planner) and the adapter as one static
# library with an installable CMake package, and an example that replays a measurement log.
#
#   cmake -S firmware_module -B build -DGEN_DIR=$PWD/generated/double && cmake --build build
#   cmake --install build --prefix /opt/sp_payload      # then: find_package(sp_payload REQUIRED)
#   build/sp_replay log.csv X_REF Y_REF Z_REF > commands.csv
#   build/sp_companion --help                             # the MAVLink offboard controller (docs/companion.md)
#
# sp_companion needs the MAVLink C library, generated here at build time by the official generator
# of the installed pymavlink (its mavgen and the wheel's common dialect): nothing of MAVLink is
# committed.  -DSP_COMPANION=OFF builds without it; -DPython3_EXECUTABLE=... picks the interpreter.
cmake_minimum_required(VERSION 3.16)
project(sp_payload VERSION 0.1.0 LANGUAGES C)

set(GEN_DIR "${CMAKE_CURRENT_SOURCE_DIR}/../generated/float" CACHE PATH "directory of the generated code")
foreach(f sp_kf.c sp_mpc.c sp_plan.c)
    if(NOT EXISTS "${GEN_DIR}/${f}")
        message(FATAL_ERROR "GEN_DIR='${GEN_DIR}' has no ${f}: run python -m codegen generate --out DIR first")
    endif()
endforeach()
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
    set(CMAKE_BUILD_TYPE Release CACHE STRING "" FORCE)
endif()

add_library(sp_payload STATIC
    "${GEN_DIR}/sp_kf.c" "${GEN_DIR}/sp_mpc.c" "${GEN_DIR}/sp_plan.c" adapter/sp_adapter.c)
target_include_directories(sp_payload PUBLIC
    "$<BUILD_INTERFACE:${GEN_DIR}>" "$<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/adapter>"
    "$<INSTALL_INTERFACE:include/sp_payload>")
set_target_properties(sp_payload PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
target_compile_options(sp_payload PRIVATE -std=c99 -pedantic -Wall -Wextra -Wconversion -Wdouble-promotion -Werror)
target_link_libraries(sp_payload PUBLIC m)

add_executable(sp_replay examples/replay.c)
target_link_libraries(sp_replay PRIVATE sp_payload)
target_compile_options(sp_replay PRIVATE -Wall -Wextra -Werror)

include(GNUInstallDirs)
option(SP_COMPANION "build sp_companion (needs Python with pymavlink)" ON)
if(SP_COMPANION)
    find_package(Python3 REQUIRED COMPONENTS Interpreter)
    find_package(Threads REQUIRED)
    execute_process(
        COMMAND "${Python3_EXECUTABLE}" -c "import os, pymavlink; print(os.path.dirname(pymavlink.__file__))"
        OUTPUT_VARIABLE PYMAVLINK_DIR OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE pymavlink_rc)
    set(MAVLINK_XML "${PYMAVLINK_DIR}/dialects/v20/common.xml")
    if(NOT pymavlink_rc EQUAL 0 OR NOT EXISTS "${MAVLINK_XML}")
        message(FATAL_ERROR "sp_companion: ${Python3_EXECUTABLE} has no pymavlink with dialects/v20/common.xml "
                            "(pip install pymavlink, or -DSP_COMPANION=OFF)")
    endif()
    set(MAVLINK_DIR "${CMAKE_CURRENT_BINARY_DIR}/mavlink")
    add_custom_command(
        OUTPUT "${MAVLINK_DIR}/common/mavlink.h"
        COMMAND "${Python3_EXECUTABLE}" -m pymavlink.tools.mavgen --lang=C --wire-protocol=2.0
                "--output=${MAVLINK_DIR}" "${MAVLINK_XML}"
        DEPENDS "${MAVLINK_XML}"
        COMMENT "mavgen: MAVLink 2 C library from ${MAVLINK_XML}")
    add_custom_target(mavlink_c DEPENDS "${MAVLINK_DIR}/common/mavlink.h")
    add_executable(sp_companion companion/sp_companion.c companion/spc_core.c)
    add_dependencies(sp_companion mavlink_c)
    set_target_properties(sp_companion PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
    # the generated MAVLink headers are a system include: they do not pass -Wpedantic (unnamed unions)
    # or -Waddress-of-packed-member; our own code does
    target_include_directories(sp_companion SYSTEM PRIVATE "${MAVLINK_DIR}")
    target_include_directories(sp_companion PRIVATE companion)
    target_compile_options(sp_companion PRIVATE -Wall -Wextra -Wpedantic -Wshadow -Wdouble-promotion -Werror)
    target_link_libraries(sp_companion PRIVATE sp_payload Threads::Threads m)
    install(TARGETS sp_companion RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
endif()

install(TARGETS sp_payload EXPORT sp_payloadTargets ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(FILES "${GEN_DIR}/sp_kf.h" "${GEN_DIR}/sp_mpc.h" "${GEN_DIR}/sp_plan.h" "${GEN_DIR}/manifest.json"
              adapter/sp_adapter.h DESTINATION include/sp_payload)
install(TARGETS sp_replay RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(EXPORT sp_payloadTargets NAMESPACE sp_payload:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/sp_payload)
include(CMakePackageConfigHelpers)
configure_package_config_file(cmake/sp_payloadConfig.cmake.in "${CMAKE_CURRENT_BINARY_DIR}/sp_payloadConfig.cmake"
    INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/sp_payload)
write_basic_package_version_file("${CMAKE_CURRENT_BINARY_DIR}/sp_payloadConfigVersion.cmake"
    COMPATIBILITY SameMajorVersion)
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/sp_payloadConfig.cmake" "${CMAKE_CURRENT_BINARY_DIR}/sp_payloadConfigVersion.cmake"
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/sp_payload)
