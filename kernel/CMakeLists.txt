cmake_minimum_required(VERSION 3.25)
project(fjrc_kernel LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)

find_package(Python 3.11 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(nanobind CONFIG REQUIRED)

# The cmeel packages of the build environment (cmeel-eigen, libpinocchio, cmeel-boost) install
# under <site-packages>/cmeel.prefix; cmeel tells where.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m cmeel cmake
  OUTPUT_VARIABLE CMEEL_PREFIX_PATH
  OUTPUT_STRIP_TRAILING_WHITESPACE
  COMMAND_ERROR_IS_FATAL ANY)
list(APPEND CMAKE_PREFIX_PATH ${CMEEL_PREFIX_PATH})
find_package(Eigen3 3.4 CONFIG REQUIRED)
find_path(PINOCCHIO_INCLUDE_DIR pinocchio/algorithm/aba.hpp REQUIRED)
find_path(BOOST_INCLUDE_DIR boost/fusion/container/vector.hpp REQUIRED)

# NOMINSIZE: nanobind would otherwise compile the module with -Os
nanobind_add_module(fjrc_kernel NB_STATIC NOMINSIZE src/fjrc_kernel.cpp)
target_include_directories(fjrc_kernel SYSTEM PRIVATE ${PINOCCHIO_INCLUDE_DIR} ${BOOST_INCLUDE_DIR})
# Pinocchio's own interface definitions (pinocchio::pinocchio_headers), without its targets,
# which would link boost_serialization; no PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION, so every
# algorithm is instantiated here instead of taken from libpinocchio.
target_compile_definitions(fjrc_kernel PRIVATE
  BOOST_MPL_LIMIT_LIST_SIZE=30 BOOST_MPL_LIMIT_VECTOR_SIZE=30
  BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS BOOST_FUSION_INVOKE_MAX_ARITY=12)
target_link_libraries(fjrc_kernel PRIVATE Eigen3::Eigen)

install(TARGETS fjrc_kernel LIBRARY DESTINATION .)
