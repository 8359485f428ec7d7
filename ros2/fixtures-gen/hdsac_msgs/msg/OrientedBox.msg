# An oriented 3D box around one object, for perception stacks without vision_msgs.
# Poses and velocities are in the frame of the enclosing message's header.

# Id of the object, stable across messages (may be empty).
string id
# Centre of the box; the orientation turns the box's axes into the frame.
geometry_msgs/Pose center
# Full extents along the box's own x (length), y (width) and z (height) axes, in metres.
geometry_msgs/Vector3 size
# Velocity of the box centre, in m/s.
geometry_msgs/Vector3 velocity
