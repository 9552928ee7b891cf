# payloadstl_msgs/msg/SimInfo (DDS: payloadstl_msgs::msg::dds_::SimInfo_)
# What the simulator serves, published once (reliable, transient local) before the first state.
string scenario
string backend          # "analytic", "ideal", "mujoco"
float64 physics_dt      # s
float64 period          # control period, s
string mode             # "lockstep" or "realtime"
string[] disturbances   # the disturbance kinds the backend models
uint32 n_uavs
