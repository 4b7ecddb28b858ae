# Builds one FMU's binaries (FMI 2.0 and FMI 3.0 shared libraries) from the generic FMI layer, the five-bar
# core and the FMU's model file; with FMU_BUILD_TOOLS also the core as a plain shared library (for the ctypes
# cross-checks) and the C benchmark driver. Driven by build_scripts/build.py (`fivebar build`).
cmake_minimum_required(VERSION 3.16)
project(fivebar_fmu C)

set(FMU_MODEL "" CACHE STRING "model identifier, e.g. FiveBarPlant")
set(FMU_MODEL_SOURCE "" CACHE STRING "model file relative to fmu_src/, e.g. plant/plant_model.c")
set(FMU_GEN_DIR "" CACHE PATH "directory with the generated model_variables.h/.c")
set(FMI_INCLUDE_DIR "" CACHE PATH "FMI 2/3 headers (the installed fmpy's c-code directory)")
option(FMU_BUILD_TOOLS "also build libfivebar_core and the benchmark driver" OFF)
option(FMU_WARNINGS_AS_ERRORS "treat compiler warnings as errors" ON)

foreach(var FMU_MODEL FMU_MODEL_SOURCE FMU_GEN_DIR FMI_INCLUDE_DIR)
  if(NOT ${var})
    message(FATAL_ERROR "${var} is not set")
  endif()
endforeach()

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
set(CMAKE_C_VISIBILITY_PRESET hidden)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

if(MSVC)
  set(FMU_WARN /W4)
  if(FMU_WARNINGS_AS_ERRORS)
    list(APPEND FMU_WARN /WX)
  endif()
else()
  set(FMU_WARN -Wall -Wextra -pedantic -Wshadow -Wstrict-prototypes -Wmissing-prototypes)
  if(FMU_WARNINGS_AS_ERRORS)
    list(APPEND FMU_WARN -Werror)
  endif()
endif()

set(SRC ${CMAKE_CURRENT_SOURCE_DIR})
set(COMMON_SOURCES ${SRC}/fmi/instance.c ${SRC}/core/fivebar.c ${SRC}/${FMU_MODEL_SOURCE}
                   ${FMU_GEN_DIR}/model_variables.c)

foreach(v 2 3)
  set(t ${FMU_MODEL}_fmi${v})
  add_library(${t} SHARED ${SRC}/fmi/fmi${v}.c ${COMMON_SOURCES})
  target_include_directories(${t} PRIVATE ${SRC} ${FMU_GEN_DIR})
  # third-party headers: SYSTEM, so their own warnings do not fail our -Werror build
  target_include_directories(${t} SYSTEM PRIVATE ${FMI_INCLUDE_DIR})
  target_compile_options(${t} PRIVATE ${FMU_WARN})
  set_target_properties(${t} PROPERTIES OUTPUT_NAME ${FMU_MODEL} PREFIX ""
                        LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/fmi${v}
                        RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/fmi${v})
  if(WIN32)
    # self-contained DLL: no libgcc / winpthread DLLs needed next to it
    if(NOT MSVC)
      target_link_options(${t} PRIVATE -static-libgcc -static -s)
    endif()
  else()
    target_link_libraries(${t} PRIVATE m)
  endif()
endforeach()

if(FMU_BUILD_TOOLS)
  add_library(fivebar_core SHARED ${SRC}/core/fivebar.c)
  target_include_directories(fivebar_core PRIVATE ${SRC})
  target_compile_definitions(fivebar_core PRIVATE FB_BUILD_SHARED_CORE)
  target_compile_options(fivebar_core PRIVATE ${FMU_WARN})
  set_target_properties(fivebar_core PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)
  if(NOT WIN32)
    target_link_libraries(fivebar_core PRIVATE m)
    add_executable(bench_driver ${SRC}/tools/bench_driver.c)
    target_include_directories(bench_driver SYSTEM PRIVATE ${FMI_INCLUDE_DIR})
    target_compile_options(bench_driver PRIVATE ${FMU_WARN})
    # POSIX clock_gettime and dlopen
    target_compile_definitions(bench_driver PRIVATE _POSIX_C_SOURCE=200809L)
    target_link_libraries(bench_driver PRIVATE ${CMAKE_DL_LIBS} m)
    set_target_properties(bench_driver PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
  endif()
endif()
