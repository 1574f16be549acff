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

# Every .cpp in cpp/ belongs to the one extension module: the math files
# (no Python) and the bind_<area>.cpp files that expose them.
file(GLOB SNEROADSEG_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cpp/*.cpp)

python_add_library(_core MODULE ${SNEROADSEG_SOURCES} WITH_SOABI)
target_include_directories(_core PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/cpp)
target_link_libraries(_core PRIVATE pybind11::headers Eigen3::Eigen Threads::Threads)
target_compile_definitions(_core PRIVATE VERSION_INFO=${PROJECT_VERSION} EIGEN_DONT_PARALLELIZE)

# -O3 without -ffast-math: results must be bit-identical across thread counts
# and close to the NumPy references, so no reassociation of floating point.
# -ffp-contract=off: no fused multiply-add either, so an opt-in -march=native
# build (which has FMA) gives the same bits as the portable default.
target_compile_options(_core PRIVATE $<$<CONFIG:Release>:-O3> -ffp-contract=off -Wall -Wextra)
# The inverse-depth fit is written branch-free for the vectoriser, which needs
# these two to vectorise sqrt and selects; neither changes any IEEE result.
set_source_files_properties(cpp/normals_fit.cpp PROPERTIES COMPILE_OPTIONS "-fno-math-errno;-fno-trapping-math")
if(SNEROADSEG_NATIVE)
  target_compile_options(_core PRIVATE -march=native)
endif()
if(SNEROADSEG_SANITIZE)
  target_compile_options(_core PRIVATE -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  target_link_options(_core PRIVATE -fsanitize=address,undefined)
endif()

install(TARGETS _core DESTINATION sneroadseg)
