# Builds binaries/Faulty.so; packaging into the .fmu is done by fmus/build.py.
#   cmake -S fmus/faulty -B <dir> -DFMI_HEADERS_DIR=<fmpy>/c-code && cmake --build <dir>
# The FMU's sources/ holds this file too, so an unpacked FMU rebuilds the same way:
#   cmake -S <unpacked FMU>/sources -B <dir> -DFMI_HEADERS_DIR=<FMI 2.0 headers> && ...
cmake_minimum_required(VERSION 3.16)
project(Faulty LANGUAGES C)

# The shared FMI 2.0 build (fmi2_fmu.cmake, beside the skeleton): in fmus/fmi2_common/ in the
# repository, beside this file in an FMU's sources/.
if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/fmi2_fmu.cmake")
  include("${CMAKE_CURRENT_SOURCE_DIR}/fmi2_fmu.cmake")
else()
  include("${CMAKE_CURRENT_SOURCE_DIR}/../fmi2_common/fmi2_fmu.cmake")
endif()

fmi2_fmu(Faulty SOURCES faulty.c GUID_HEADER faulty.h GUID_MACRO FAULTY_GUID)
