# Builds binaries/<platform>/BoltPolicy.so from policy_fmu.c, the shared FMI 2.0 skeleton
# (fmi2_skeleton.c/.h, fmi2_fmu.cmake) and the generated policy_model.h (weights as
# constants; written by `bolttwin export RUN_DIR --fmu OUT.fmu`, which packages the .fmu).
# The FMU's sources/ holds these files and this one, so any tool can rebuild it:
#   cmake -S sources -B <dir> -DFMI_HEADERS_DIR=<FMI 2.0 headers> && cmake --build <dir>
cmake_minimum_required(VERSION 3.16)
project(BoltPolicy LANGUAGES C)

# The shared FMI 2.0 build (fmi2_fmu.cmake, beside the skeleton): in fmus/fmi2_common/ in the
# repository, beside this file in an FMU's sources/.
if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/fmi2_fmu.cmake")
  include("${CMAKE_CURRENT_SOURCE_DIR}/fmi2_fmu.cmake")
else()
  include("${CMAKE_CURRENT_SOURCE_DIR}/../fmi2_common/fmi2_fmu.cmake")
endif()

# No -ffast-math and no FMA contraction: the float arithmetic must stay the IEEE one torch
# does. Without a modelDescription.xml (sources/ copied on their own) the GUID is not checked.
fmi2_fmu(BoltPolicy SOURCES policy_fmu.c GUID_HEADER policy_model.h GUID_MACRO POLICY_GUID
         MODEL_DESCRIPTION_OPTIONAL COMPILE_OPTIONS -ffp-contract=off)
