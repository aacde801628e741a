# Passed as CMAKE_PROJECT_INCLUDE by build.py. The rosidl wheels export their *__rosidl_generator_py
# targets with the include directories of the machine that built them (/opt/python/cp3xx-.../); at the end
# of the configure step this swaps those for this machine's Python and NumPy headers.
function(yolopoint_fix_wheel_includes)
  find_package(Python3 REQUIRED COMPONENTS Development NumPy)
  get_directory_property(targets DIRECTORY "${CMAKE_SOURCE_DIR}" IMPORTED_TARGETS)
  foreach(target IN LISTS targets)
    get_target_property(dirs ${target} INTERFACE_INCLUDE_DIRECTORIES)
    if(dirs MATCHES "^/opt/python/|;/opt/python/")
      list(FILTER dirs EXCLUDE REGEX "^/opt/python/")
      list(APPEND dirs ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
      set_target_properties(${target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${dirs}")
    endif()
  endforeach()
endfunction()
cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL yolopoint_fix_wheel_includes)
