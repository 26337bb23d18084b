# Builds binaries/<platform>/BoltPolicy.so from policy_fmu.c, the shared FMI 2.0 skeleton
# (fmi2_skeleton.c/.h) and the generated policy_model.h (weights as constants; written by
# `bolttwin export RUN_DIR --fmu OUT.fmu`, which packages the .fmu). The FMU's sources/ holds
# these files and this one, so any tool can rebuild it:
#   cmake -S sources -B <dir> -DFMI_HEADERS_DIR=<FMI 2.0 headers> && cmake --build <dir>
cmake_minimum_required(VERSION 3.16)
project(BoltPolicy LANGUAGES C)

set(FMI_HEADERS_DIR "" CACHE PATH "Folder with the FMI 2.0 headers (FMPy's c-code folder)")
if(NOT EXISTS "${FMI_HEADERS_DIR}/fmi2Functions.h")
  message(FATAL_ERROR "FMI_HEADERS_DIR='${FMI_HEADERS_DIR}' has no fmi2Functions.h; pass "
                      "-DFMI_HEADERS_DIR=<fmpy package>/c-code")
endif()

# The skeleton: beside this file in the export's build folder and in the FMU's sources/,
# in fmus/fmi2_common/ in the repository.
set(FMI2_SKELETON_DIR "${CMAKE_CURRENT_SOURCE_DIR}/../fmi2_common")
if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/fmi2_skeleton.c")
  set(FMI2_SKELETON_DIR "${CMAKE_CURRENT_SOURCE_DIR}")
endif()

# Beside a modelDescription.xml (the export's build folder) its GUID must be the binary's.
if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/modelDescription.xml")
  file(READ "${CMAKE_CURRENT_SOURCE_DIR}/modelDescription.xml" _md)
  file(READ "${CMAKE_CURRENT_SOURCE_DIR}/policy_model.h" _hdr)
  string(REGEX MATCH "guid=\"([^\"]+)\"" _ "${_md}")
  set(_md_guid "${CMAKE_MATCH_1}")
  string(REGEX MATCH "POLICY_GUID \"([^\"]+)\"" _ "${_hdr}")
  set(_hdr_guid "${CMAKE_MATCH_1}")
  if(NOT _md_guid STREQUAL _hdr_guid OR _md_guid STREQUAL "")
    message(FATAL_ERROR "GUID mismatch: modelDescription.xml has '${_md_guid}', "
                        "policy_model.h has '${_hdr_guid}'")
  endif()
endif()

if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

add_library(BoltPolicy SHARED policy_fmu.c "${FMI2_SKELETON_DIR}/fmi2_skeleton.c")
target_include_directories(BoltPolicy PRIVATE "${FMI_HEADERS_DIR}" "${CMAKE_CURRENT_SOURCE_DIR}"
                                              "${FMI2_SKELETON_DIR}")
# no -ffast-math: the float arithmetic must stay the IEEE one torch does
target_compile_options(BoltPolicy PRIVATE -Wall -Wextra -Wno-unused-parameter -ffp-contract=off)
target_link_libraries(BoltPolicy PRIVATE m)
set_target_properties(BoltPolicy PROPERTIES
  PREFIX ""
  C_STANDARD 99
  C_STANDARD_REQUIRED ON
  C_VISIBILITY_PRESET hidden
  LIBRARY_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/binaries")
