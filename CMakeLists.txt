cmake_minimum_required(VERSION 3.18)
project(avio_cpp_factors LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

option(AVIO_BUILD_TESTS "Build the C++ unit tests (ctest)" ON)
option(AVIO_COPY_MODULE_TO_SOURCE "Standalone build: copy the module into avio/ for in-place use" ON)

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)

# Eigen and pybind11 come from PyPI (cmeel-eigen, pybind11): ask the interpreter where they live.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c
    "import os, sys; print(';'.join(os.path.join(p, 'cmeel.prefix') for p in sys.path if os.path.isdir(os.path.join(p, 'cmeel.prefix'))))"
  OUTPUT_VARIABLE AVIO_CMEEL_PREFIXES OUTPUT_STRIP_TRAILING_WHITESPACE)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m pybind11 --cmakedir
  OUTPUT_VARIABLE AVIO_PYBIND11_DIR OUTPUT_STRIP_TRAILING_WHITESPACE)
list(APPEND CMAKE_PREFIX_PATH ${AVIO_CMEEL_PREFIXES} ${AVIO_PYBIND11_DIR})

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(pybind11 CONFIG REQUIRED)

# Header-only kernels shared by the Python module and the C++ tests.
add_library(avio_kernels INTERFACE)
target_include_directories(avio_kernels INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/cpp_factors/include)
target_link_libraries(avio_kernels INTERFACE Eigen3::Eigen)

file(GLOB AVIO_BINDING_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/cpp_factors/src/*.cpp)
pybind11_add_module(_cpp MODULE ${AVIO_BINDING_SOURCES})
target_link_libraries(_cpp PRIVATE avio_kernels)
target_compile_options(_cpp PRIVATE -O3)
install(TARGETS _cpp LIBRARY DESTINATION avio)
if(NOT SKBUILD AND AVIO_COPY_MODULE_TO_SOURCE)
  # Standalone build: drop a copy next to the sources so the checkout is importable as is.
  add_custom_command(TARGET _cpp POST_BUILD
    COMMAND ${CMAKE_COMMAND} -E copy $<TARGET_FILE:_cpp> ${CMAKE_CURRENT_SOURCE_DIR}/avio/)
endif()

if(AVIO_BUILD_TESTS)
  enable_testing()
  file(GLOB AVIO_CPP_TESTS ${CMAKE_CURRENT_SOURCE_DIR}/cpp_factors/tests/test_*.cpp)
  foreach(test_src ${AVIO_CPP_TESTS})
    get_filename_component(test_name ${test_src} NAME_WE)
    add_executable(${test_name} ${test_src})
    target_link_libraries(${test_name} PRIVATE avio_kernels)
    add_test(NAME ${test_name} COMMAND ${test_name})
  endforeach()
endif()
