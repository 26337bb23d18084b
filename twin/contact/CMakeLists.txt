# Builds bolt_contact.so, the compiled contact law twin/bolt_model.py loads with ctypes
# (and fmus/bolt_exudyn ships in the FMU's resources). Built by fmus/build.py:
#   cmake -S twin/contact -B <dir> && cmake --build <dir>
cmake_minimum_required(VERSION 3.16)
project(BoltContact LANGUAGES CXX)

if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

add_library(bolt_contact SHARED bolt_contact.cpp)
# No -ffast-math: the compiled law must agree with the Python reference to rounding.
target_compile_options(bolt_contact PRIVATE -Wall -Wextra -Wpedantic)
set_target_properties(bolt_contact PROPERTIES
  PREFIX ""
  CXX_STANDARD 17
  CXX_STANDARD_REQUIRED ON
  CXX_VISIBILITY_PRESET hidden
  LIBRARY_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/lib")
# The library runs inside whatever process loads the FMU: link the C++ runtime statically so
# it needs nothing beyond libc and libm there.
target_link_options(bolt_contact PRIVATE -static-libstdc++ -static-libgcc)
