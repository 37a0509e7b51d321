# Timed payload waypoints for the payload MPC (NED world frame, like vehicle_local_position).
uint64 timestamp          # time since system start (microseconds)
uint64 t0                 # [us] time the waypoint times are relative to (hrt clock)
uint8 count               # number of valid waypoints (1 .. 64)
float32[64] t             # [s] time of each waypoint after t0, strictly increasing
float32[64] x             # [m] payload position, north
float32[64] y             # [m] payload position, east
float32[64] z             # [m] payload position, down
