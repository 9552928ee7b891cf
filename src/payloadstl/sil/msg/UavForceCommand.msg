# payloadstl_msgs/msg/UavForceCommand (DDS: payloadstl_msgs::msg::dds_::UavForceCommand_)
# The force each UAV applies to the payload system, held until the next command.
# World frame ENU (x east, y north, z up), newtons; yaw in rad about z (ENU).
std_msgs/Header header
uint32 seq          # the plant state this command answers (lockstep), then +1 per step
float64 duration    # how long to hold it, s (0: end of the flight)
float64[] forces    # 3 N values: UAV 1 (fx, fy, fz), UAV 2, ...
float64[] yaw       # N values
