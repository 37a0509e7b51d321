# A downstream project: uses the installed package (cmake --install of firmware_module).
cmake_minimum_required(VERSION 3.16)
project(sp_consumer LANGUAGES C)
find_package(sp_payload 0.1 REQUIRED)
add_executable(consumer main.c)
target_link_libraries(consumer PRIVATE sp_payload::sp_payload)
