# The route ahead, checkpoints in driving order, in header.frame_id.
std_msgs/Header header
hdsac_msgs/RouteCheckpoint[] checkpoints
