cmake_minimum_required(VERSION 3.16)
project(cdpr_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(action_msgs REQUIRED)
find_package(unique_identifier_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/PlatformState.msg"
  "msg/PlatformReference.msg"
  "msg/CableTensions.msg"
  "msg/TensionBounds.msg"
  "msg/CollisionEvent.msg"
  "msg/ControllerStatus.msg"
  "msg/WrapState.msg"
  "msg/StateEstimate.msg"
  "action/MoveTo.action"
  DEPENDENCIES std_msgs geometry_msgs builtin_interfaces action_msgs unique_identifier_msgs
)

# PyPI ROS wheels export include folders of the machine they were built on
# (e.g. /opt/python/cp311-cp311/include/python3.11). CMake refuses imported targets with
# non-existent include paths, so drop those entries. On a normal ROS install every path exists
# and this loop changes nothing.
foreach(_dep std_msgs geometry_msgs builtin_interfaces action_msgs unique_identifier_msgs service_msgs)
  foreach(_gen rosidl_generator_py rosidl_typesupport_c rosidl_generator_c rosidl_typesupport_introspection_c
               rosidl_typesupport_fastrtps_c rosidl_typesupport_cpp rosidl_generator_cpp)
    set(_target "${_dep}::${_dep}__${_gen}")
    if(TARGET ${_target})
      get_target_property(_incs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
      if(_incs)
        set(_kept "")
        foreach(_inc ${_incs})
          if(EXISTS "${_inc}" OR _inc MATCHES "^\\$<")
            list(APPEND _kept "${_inc}")
          endif()
        endforeach()
        set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
      endif()
    endif()
  endforeach()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
