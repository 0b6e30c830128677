"""The live ground station: mocap over zenoh in, PX4 offboard over MAVLink out, on the wall clock."""
