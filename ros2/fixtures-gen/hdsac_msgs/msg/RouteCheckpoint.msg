# One checkpoint of a planned route and the high-level command to follow after it.
uint8 COMMAND_FOLLOW_LANE=0
uint8 COMMAND_LEFT=1
uint8 COMMAND_RIGHT=2
uint8 COMMAND_STRAIGHT=3

# Position in the frame of the enclosing Route's header, in metres.
geometry_msgs/Point position
# One of the COMMAND_* values above.
uint8 command
