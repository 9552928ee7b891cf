# payloadstl_msgs/msg/Robustness (DDS: payloadstl_msgs::msg::dds_::Robustness_)
# The online monitor's robust satisfaction interval of the mission at t = 0 (m for distance
# predicates) after the samples up to header.stamp, and the barrier value b.
std_msgs/Header header
float64 lo
float64 hi
string verdict          # "satisfied", "violated" or "open"
float64 b
