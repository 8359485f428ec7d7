# A normalised drive command, for vehicles driven by steering, throttle and brake.
std_msgs/Header header
# Steering in [-1, 1]; positive turns left (counter-clockwise seen from above).
float32 steer
# Throttle in [0, 1].
float32 throttle
# Brake in [0, 1].
float32 brake
