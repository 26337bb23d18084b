# Builds joint_kinematics.so, the compiled joint model twin/compiled_kinematics.py loads with
# ctypes (the environment's fast path; twin/kinematics.py is the reference). Built by
# fmus/build.py:   cmake -S twin/kinematics_c -B <dir> && cmake --build <dir>
cmake_minimum_required(VERSION 3.16)
project(JointKinematics LANGUAGES C)

if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

add_library(joint_kinematics SHARED joint_kinematics.c)
# The same floats as the Python reference: no -ffast-math, and no a * b + c contracted into
# an FMA (Python rounds every operation).
target_compile_options(joint_kinematics PRIVATE -Wall -Wextra -Wpedantic -ffp-contract=off
                       -fno-fast-math)
target_link_libraries(joint_kinematics PRIVATE m)
set_target_properties(joint_kinematics PROPERTIES
  PREFIX ""
  C_STANDARD 99
  C_STANDARD_REQUIRED ON
  C_EXTENSIONS ON
  C_VISIBILITY_PRESET default
  LIBRARY_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/lib")
