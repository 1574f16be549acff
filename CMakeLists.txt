cmake_minimum_required(VERSION 3.18)
project(sneroadseg LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

option(SNEROADSEG_NATIVE "Tune for the build machine (-march=native); off by default so wheels run on any x86-64" OFF)
option(SNEROADSEG_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)

find_package(Python REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 CONFIG REQUIRED)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(Threads REQUIRED)

# The C++ math (every cpp/*.cpp but the bindings) is a static library that
# never sees pybind11 or Python's headers: "the math knows nothing of Python"
# is enforced by the build. The bind_<area>.cpp files and module.cpp wrap it
# into the one extension module, _core.
file(GLOB SNEROADSEG_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cpp/*.cpp)
file(GLOB SNEROADSEG_BINDINGS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cpp/bind_*.cpp)
list(APPEND SNEROADSEG_BINDINGS ${CMAKE_CURRENT_SOURCE_DIR}/cpp/module.cpp)
set(SNEROADSEG_MATH ${SNEROADSEG_SOURCES})
list(REMOVE_ITEM SNEROADSEG_MATH ${SNEROADSEG_BINDINGS})

add_library(sneroadseg_math STATIC ${SNEROADSEG_MATH})
set_target_properties(sneroadseg_math PROPERTIES POSITION_INDEPENDENT_CODE ON)
target_include_directories(sneroadseg_math PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/cpp)
target_link_libraries(sneroadseg_math PUBLIC Eigen3::Eigen Threads::Threads)
target_compile_definitions(sneroadseg_math PUBLIC EIGEN_DONT_PARALLELIZE)

python_add_library(_core MODULE ${SNEROADSEG_BINDINGS} WITH_SOABI)
target_link_libraries(_core PRIVATE sneroadseg_math pybind11::headers)

# -O3 without -ffast-math: results must be bit-identical across thread counts
# and close to the NumPy references, so no reassociation of floating point.
# -ffp-contract=off: no fused multiply-add either, so an opt-in -march=native
# build (which has FMA) gives the same bits as the portable default.
foreach(t sneroadseg_math _core)
  target_compile_options(${t} PRIVATE $<$<CONFIG:Release>:-O3> -ffp-contract=off -Wall -Wextra)
endforeach()
# The inverse-depth fit (cpp/normals_fit*.cpp) is written branch-free for the
# vectoriser, which needs these two to vectorise sqrt and selects; neither
# changes any IEEE result.
set_source_files_properties(cpp/normals_fit.cpp cpp/normals_fit_windows.cpp
  cpp/normals_fit_windows_avx2.cpp cpp/normals_fit_choose_avx2.cpp
  PROPERTIES COMPILE_OPTIONS "-fno-math-errno;-fno-trapping-math")
if(SNEROADSEG_NATIVE)
  target_compile_options(sneroadseg_math PRIVATE -march=native)
  target_compile_options(_core PRIVATE -march=native)
endif()
if(SNEROADSEG_SANITIZE)
  target_compile_options(sneroadseg_math PUBLIC -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  target_link_options(sneroadseg_math PUBLIC -fsanitize=address,undefined)
endif()

install(TARGETS _core DESTINATION sneroadseg)
