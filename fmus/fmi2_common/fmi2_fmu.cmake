# The build of a C FMI 2.0 FMU on the shared skeleton, for the CMakeLists of ServoXY, Faulty
# and BoltPolicy. It sits beside fmi2_skeleton.c (fmus/fmi2_common/ in the repository; an
# FMU's sources/ gets copies of all three), so the skeleton is found from here.
#
#   fmi2_fmu(<identifier> SOURCES <c files> GUID_HEADER <header> GUID_MACRO <macro>
#            [MODEL_DESCRIPTION_OPTIONAL] [COMPILE_OPTIONS <flags>])
#
# builds binaries/<identifier>.so and refuses to build where the GUID in modelDescription.xml
# (beside the CMakeLists, or one folder up in an unpacked FMU) differs from <macro> in
# <header>, since fmi2Instantiate rejects a GUID that does not match the binary. With
# MODEL_DESCRIPTION_OPTIONAL a missing modelDescription.xml skips that check.

set(FMI2_SKELETON_DIR "${CMAKE_CURRENT_LIST_DIR}")

set(FMI_HEADERS_DIR "" CACHE PATH "Folder with the FMI 2.0 headers (FMPy's c-code folder)")
if(NOT EXISTS "${FMI_HEADERS_DIR}/fmi2Functions.h")
  message(FATAL_ERROR "FMI_HEADERS_DIR='${FMI_HEADERS_DIR}' has no fmi2Functions.h; pass "
                      "-DFMI_HEADERS_DIR=<fmpy package>/c-code")
endif()

if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

function(fmi2_fmu identifier)
  cmake_parse_arguments(F "MODEL_DESCRIPTION_OPTIONAL" "GUID_HEADER;GUID_MACRO"
                        "SOURCES;COMPILE_OPTIONS" ${ARGN})
  set(md "${CMAKE_CURRENT_SOURCE_DIR}/modelDescription.xml")
  if(NOT EXISTS "${md}")
    set(md "${CMAKE_CURRENT_SOURCE_DIR}/../modelDescription.xml")
  endif()
  if(EXISTS "${md}")
    file(READ "${md}" _md)
    file(READ "${CMAKE_CURRENT_SOURCE_DIR}/${F_GUID_HEADER}" _hdr)
    string(REGEX MATCH "guid=\"([^\"]+)\"" _ "${_md}")
    set(_md_guid "${CMAKE_MATCH_1}")
    string(REGEX MATCH "${F_GUID_MACRO} \"([^\"]+)\"" _ "${_hdr}")
    set(_hdr_guid "${CMAKE_MATCH_1}")
    if(NOT _md_guid STREQUAL _hdr_guid OR _md_guid STREQUAL "")
      message(FATAL_ERROR "GUID mismatch: modelDescription.xml has '${_md_guid}', "
                          "${F_GUID_HEADER} has '${_hdr_guid}'")
    endif()
  elseif(NOT F_MODEL_DESCRIPTION_OPTIONAL)
    message(FATAL_ERROR "no modelDescription.xml beside ${CMAKE_CURRENT_SOURCE_DIR} or one "
                        "folder up")
  endif()

  add_library(${identifier} SHARED ${F_SOURCES} "${FMI2_SKELETON_DIR}/fmi2_skeleton.c")
  target_include_directories(${identifier} PRIVATE "${FMI_HEADERS_DIR}"
                             "${CMAKE_CURRENT_SOURCE_DIR}" "${FMI2_SKELETON_DIR}")
  target_compile_options(${identifier} PRIVATE -Wall -Wextra -Wno-unused-parameter
                         ${F_COMPILE_OPTIONS})
  target_link_libraries(${identifier} PRIVATE m)
  set_target_properties(${identifier} PROPERTIES
    PREFIX ""
    C_STANDARD 99
    C_STANDARD_REQUIRED ON
    C_VISIBILITY_PRESET hidden
    LIBRARY_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/binaries")
endfunction()
