cmake_minimum_required(VERSION 3.16)
project(elbow_motor_program_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/MotorProgram.msg"
  "msg/PlantStatus.msg"
  "msg/ImpedanceTrajectory.msg"
  "msg/StimulationCommand.msg"
  "msg/StimulationStatus.msg"
  "msg/GoalRejection.msg"
  "msg/ParameterEstimate.msg"
  "srv/PlanMovement.srv"
  "action/ExecuteMovement.action"
  DEPENDENCIES std_msgs builtin_interfaces action_msgs
)

ament_export_dependencies(rosidl_default_runtime)

# Workaround for the ROS 2 PyPI wheels: their exported CMake targets list
# include folders of the machine that built them (e.g.
# /opt/python/cp311-cp311/include/python3.11), which do not exist here and make
# CMake's generate step fail.  Drop every non-existent folder from the
# INTERFACE_INCLUDE_DIRECTORIES of all imported targets visible in this
# directory.  Generator expressions are kept as they are.
function(_elbow_drop_missing_include_dirs)
  get_property(_targets DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
  foreach(_target IN LISTS _targets)
    get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _dirs)
      continue()
    endif()
    set(_kept "")
    set(_changed FALSE)
    foreach(_dir IN LISTS _dirs)
      if(_dir MATCHES "^\\$<" OR EXISTS "${_dir}")
        list(APPEND _kept "${_dir}")
      else()
        set(_changed TRUE)
      endif()
    endforeach()
    if(_changed)
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
    endif()
  endforeach()
endfunction()
_elbow_drop_missing_include_dirs()

ament_package()
