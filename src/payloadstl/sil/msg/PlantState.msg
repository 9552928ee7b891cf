# payloadstl_msgs/msg/PlantState (DDS: payloadstl_msgs::msg::dds_::PlantState_)
# The whole multi-body state the controller needs, exactly (float64, rotation matrices):
# the ROS-facing streams (nav_msgs/Odometry) carry the same payload pose as quaternions.
# Each state vector: position (3, m, world ENU), rotation (9, body -> world, row-major),
# velocity (3, m/s, world), angular velocity (3, rad/s, body), then per UAV its rotation (9)
# and angular velocity (3, body).
std_msgs/Header header
uint32 seq
uint32 n_uavs
float64[] truth
float64[] estimate      # empty: the estimate is the truth (ideal sensors)
float64[] rotor_thrusts # 4 N values, newtons
bool contact            # the payload touches the ground or a hub
string status           # "ok", "failsafe", "end"
