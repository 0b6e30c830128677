"""The mock vehicle: a PX4 look-alike on MAVLink UDP, its simulated quadrotor, mock mocap, faults."""
