# The objects seen at one instant (header.stamp), in header.frame_id.
std_msgs/Header header
hdsac_msgs/OrientedBox[] boxes
