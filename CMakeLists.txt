cmake_minimum_required(VERSION 3.18...3.31)
project(bagnold_reference_engine LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.11 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(nanobind CONFIG REQUIRED)
find_package(OpenMP COMPONENTS CXX)

# Pure C++ core (no Python includes), linked into the extension module. The mixed-precision
# batch kernel is compiled twice: portably (with the run-time dispatch) and, on x86_64,
# with -mavx2 (8 float lanes; no FMA, so both builds give the same bits), chosen at run time.
add_library(bagnold_core STATIC bagnold/reference_engine/core/simulation.cpp
  bagnold/reference_engine/core/mixed_kernel.cpp)
# -fno-trapping-math lets the compiler if-convert the kernel's selects into SIMD blends (it
# assumes no floating-point trap is enabled; no result changes).
set_source_files_properties(bagnold/reference_engine/core/mixed_kernel.cpp PROPERTIES
  COMPILE_DEFINITIONS "BAGNOLD_KERNEL_NAMESPACE=portable;BAGNOLD_KERNEL_DISPATCH"
  COMPILE_OPTIONS "$<$<CXX_COMPILER_ID:GNU,Clang>:-fno-trapping-math>")
if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64|amd64")
  add_library(bagnold_kernel_avx2 OBJECT bagnold/reference_engine/core/mixed_kernel_avx2.cpp)
  target_include_directories(bagnold_kernel_avx2 PRIVATE bagnold/reference_engine/core)
  set_target_properties(bagnold_kernel_avx2 PROPERTIES POSITION_INDEPENDENT_CODE ON)
  target_compile_definitions(bagnold_kernel_avx2 PRIVATE BAGNOLD_KERNEL_NAMESPACE=avx2)
  target_compile_options(bagnold_kernel_avx2 PRIVATE
    $<$<CXX_COMPILER_ID:GNU,Clang>:-O3 -fno-math-errno -fno-trapping-math -mavx2
      -ffp-contract=off -Wall -Wextra>)
  target_sources(bagnold_core PRIVATE $<TARGET_OBJECTS:bagnold_kernel_avx2>)
  target_compile_definitions(bagnold_core PRIVATE BAGNOLD_HAVE_AVX2_BUILD)
endif()
target_include_directories(bagnold_core PUBLIC bagnold/reference_engine)
set_target_properties(bagnold_core PROPERTIES POSITION_INDEPENDENT_CODE ON)
# -O3 without -ffast-math: the force law must stay IEEE-exact (NaN detection, determinism).
# -fno-math-errno only drops the errno write of sqrt of a negative number (results unchanged).
target_compile_options(bagnold_core PUBLIC
  $<$<CXX_COMPILER_ID:GNU,Clang>:-O3 -fno-math-errno -Wall -Wextra>)
# Opt-in instruction set (pip install ... -Ccmake.define.BAGNOLD_MARCH=x86-64-v3, or native):
# the default build stays portable (CI and wheels run on any x86_64). -ffp-contract=off
# keeps multiplies and adds separately rounded, so such a build gives the same bits as the
# portable one (benchmarks/trajectory_fingerprint.py checks it); the gain is fewer
# instructions (three-operand AVX encodings), measured in benchmarks/RESULTS.md.
set(BAGNOLD_MARCH "" CACHE STRING "-march= value for the core (empty: the compiler's portable default)")
if(BAGNOLD_MARCH)
  target_compile_options(bagnold_core PUBLIC
    $<$<CXX_COMPILER_ID:GNU,Clang>:-march=${BAGNOLD_MARCH} -ffp-contract=off>)
endif()
if(OpenMP_CXX_FOUND)
  target_link_libraries(bagnold_core PUBLIC OpenMP::OpenMP_CXX)
endif()

nanobind_add_module(_core NB_STATIC bagnold/reference_engine/binding.cpp)
target_link_libraries(_core PRIVATE bagnold_core)
install(TARGETS _core LIBRARY DESTINATION bagnold/reference_engine)

# Type stubs of the binding (nanobind's stubgen imports the built module), installed next
# to it with a py.typed marker, so that the Python API of _core is typed.
nanobind_add_stub(_core_stub
  MODULE _core
  OUTPUT _core.pyi
  MARKER_FILE py.typed
  PYTHON_PATH $<TARGET_FILE_DIR:_core>
  DEPENDS _core)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/_core.pyi ${CMAKE_CURRENT_BINARY_DIR}/py.typed
  DESTINATION bagnold/reference_engine)
