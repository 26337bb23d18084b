# Builds binaries/Faulty.so; packaging into the .fmu is done by fmus/build.py.
#   cmake -S fmus/faulty -B <dir> -DFMI_HEADERS_DIR=<fmpy>/c-code && cmake --build <dir>
# The FMU's sources/ holds this file too, so an unpacked FMU rebuilds the same way:
#   cmake -S <unpacked FMU>/sources -B <dir> -DFMI_HEADERS_DIR=<FMI 2.0 headers> && ...
cmake_minimum_required(VERSION 3.16)
project(Faulty LANGUAGES C)

set(FMI_HEADERS_DIR "" CACHE PATH "Folder with the FMI 2.0 headers (FMPy's c-code folder)")
if(NOT EXISTS "${FMI_HEADERS_DIR}/fmi2Functions.h")
  message(FATAL_ERROR "FMI_HEADERS_DIR='${FMI_HEADERS_DIR}' has no fmi2Functions.h; pass "
                      "-DFMI_HEADERS_DIR=<fmpy package>/c-code")
endif()

# The shared FMI 2.0 skeleton: in fmus/fmi2_common/ in the repository, beside this file in an
# FMU's sources/ (fmus/build.py copies it there). modelDescription.xml: beside this file in
# the repository, one folder up in an unpacked FMU.
set(FMI2_SKELETON_DIR "${CMAKE_CURRENT_SOURCE_DIR}/../fmi2_common")
if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/fmi2_skeleton.c")
  set(FMI2_SKELETON_DIR "${CMAKE_CURRENT_SOURCE_DIR}")
endif()
set(MODEL_DESCRIPTION "${CMAKE_CURRENT_SOURCE_DIR}/modelDescription.xml")
if(NOT EXISTS "${MODEL_DESCRIPTION}")
  set(MODEL_DESCRIPTION "${CMAKE_CURRENT_SOURCE_DIR}/../modelDescription.xml")
endif()

# The GUID lives in faulty.h and modelDescription.xml; refuse to build if they disagree,
# since fmi2Instantiate rejects a GUID that does not match the binary.
file(READ "${MODEL_DESCRIPTION}" _md)
file(READ "${CMAKE_CURRENT_SOURCE_DIR}/faulty.h" _hdr)
string(REGEX MATCH "guid=\"([^\"]+)\"" _ "${_md}")
set(_md_guid "${CMAKE_MATCH_1}")
string(REGEX MATCH "FAULTY_GUID \"([^\"]+)\"" _ "${_hdr}")
set(_hdr_guid "${CMAKE_MATCH_1}")
if(NOT _md_guid STREQUAL _hdr_guid OR _md_guid STREQUAL "")
  message(FATAL_ERROR "GUID mismatch: modelDescription.xml has '${_md_guid}', "
                      "faulty.h has '${_hdr_guid}'")
endif()

if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

add_library(Faulty SHARED faulty.c "${FMI2_SKELETON_DIR}/fmi2_skeleton.c")
target_include_directories(Faulty PRIVATE "${FMI_HEADERS_DIR}" "${FMI2_SKELETON_DIR}")
target_compile_options(Faulty PRIVATE -Wall -Wextra -Wno-unused-parameter)
target_link_libraries(Faulty PRIVATE m)
set_target_properties(Faulty PROPERTIES
  PREFIX ""
  C_STANDARD 99
  C_STANDARD_REQUIRED ON
  C_VISIBILITY_PRESET hidden
  LIBRARY_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/binaries")
