# Injected with -DCMAKE_PROJECT_INCLUDE=<this file> when ROS 2 comes from PyPI wheels
# (scripts/setup.sh and the tests' colcon builds do this; a ROS 2 from apt does not need it).
#
# Why: the wheels' exported CMake targets of the Python type support (share/<pkg>/cmake/
# export_<pkg>__rosidl_generator_pyExport.cmake) list the include directories of the machine that
# built the wheels: a Python include dir and a numpy include dir under /opt/python/cp311-cp311/.
# They do not exist here, so the generated Python extension of this package would not compile.
#
# What: at the end of configuration, every imported target of this directory that lists an
# include directory that does not exist and looks like a Python or numpy one gets this
# interpreter's (Python3_EXECUTABLE, or the first python3 on PATH) in its place.

function(_sspg_wheel_include_fixup)
  if(DEFINED Python3_EXECUTABLE)
    set(_python "${Python3_EXECUTABLE}")
  else()
    find_program(_python NAMES python3 python REQUIRED)
  endif()
  execute_process(
    COMMAND "${_python}" -c
      "import sysconfig, numpy; print(sysconfig.get_paths()['include'] + ';' + numpy.get_include())"
    OUTPUT_VARIABLE _paths OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE _rc)
  if(NOT _rc EQUAL 0)
    message(FATAL_ERROR "wheel_include_fixup: ${_python} cannot report its include dirs and numpy's")
  endif()
  list(GET _paths 0 _py_include)
  list(GET _paths 1 _np_include)
  get_property(_targets DIRECTORY "${CMAKE_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
  set(_fixed 0)
  foreach(_target IN LISTS _targets)
    get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _dirs)
      continue()
    endif()
    set(_new "")
    set(_changed FALSE)
    foreach(_dir IN LISTS _dirs)
      if(NOT EXISTS "${_dir}" AND _dir MATCHES "numpy/(_?core/)?include$")
        list(APPEND _new "${_np_include}")
        set(_changed TRUE)
      elseif(NOT EXISTS "${_dir}" AND _dir MATCHES "/include/python3\\.[0-9]+$")
        list(APPEND _new "${_py_include}")
        set(_changed TRUE)
      else()
        list(APPEND _new "${_dir}")
      endif()
    endforeach()
    if(_changed)
      list(REMOVE_DUPLICATES _new)
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_new}")
      math(EXPR _fixed "${_fixed} + 1")
    endif()
  endforeach()
  message(STATUS "wheel_include_fixup: ${_fixed} imported targets now use ${_py_include} and ${_np_include}")
endfunction()

cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL _sspg_wheel_include_fixup)
