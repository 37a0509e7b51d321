# Cross-check of a generated C Kalman filter (sp_kf.c / sp_kf.h) against an independent Eigen
# implementation of the same filter.
#
#   python3 -m codegen generate --out /tmp/eig_gen_d --precision double
#   cmake -S host_tests/eigen -B /tmp/eig_b_d -DGEN_DIR=/tmp/eig_gen_d
#   cmake --build /tmp/eig_b_d
#   /tmp/eig_b_d/kf_eigen_check VECTOR_FILE TOL_X TOL_P
cmake_minimum_required(VERSION 3.16)
project(kf_eigen_check LANGUAGES C CXX)

set(GEN_DIR "" CACHE PATH "Directory holding the generated sp_kf.h and sp_kf.c (required)")
if(NOT GEN_DIR)
    message(FATAL_ERROR "GEN_DIR is not set: pass -DGEN_DIR=<directory with sp_kf.h and sp_kf.c>")
endif()
get_filename_component(GEN_DIR_ABS "${GEN_DIR}" ABSOLUTE)
if(NOT EXISTS "${GEN_DIR_ABS}/sp_kf.c" OR NOT EXISTS "${GEN_DIR_ABS}/sp_kf.h")
    message(FATAL_ERROR "GEN_DIR='${GEN_DIR}' does not contain sp_kf.c and sp_kf.h")
endif()

# Release build with -O2 (CMake's Release default would be -O3).
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
    set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_C_FLAGS_RELEASE "-O2 -DNDEBUG")
set(CMAKE_CXX_FLAGS_RELEASE "-O2 -DNDEBUG")

find_package(Eigen3 3.3 REQUIRED NO_MODULE)

# The generated filter: strict C99, every warning an error.
add_library(sp_kf STATIC "${GEN_DIR_ABS}/sp_kf.c")
target_include_directories(sp_kf PUBLIC "${GEN_DIR_ABS}")
set_target_properties(sp_kf PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
target_compile_options(sp_kf PRIVATE
    -std=c99 -pedantic -Wall -Wextra -Wconversion -Wdouble-promotion -Werror)

# The checker: C++17.  Eigen comes in through its imported target, whose include directory
# CMake passes with -isystem, so warnings inside Eigen's headers do not trip -Werror.
add_executable(kf_eigen_check kf_eigen_check.cpp)
set_target_properties(kf_eigen_check PROPERTIES
    CXX_STANDARD 17 CXX_STANDARD_REQUIRED ON CXX_EXTENSIONS OFF)
target_compile_options(kf_eigen_check PRIVATE -Wall -Wextra -Werror)
target_link_libraries(kf_eigen_check PRIVATE sp_kf Eigen3::Eigen)
