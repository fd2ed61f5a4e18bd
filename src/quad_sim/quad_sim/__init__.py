"""The quadrotor plant: eq. (1) or a full rigid body, with its propeller group and disturbances."""
