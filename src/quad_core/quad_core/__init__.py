"""Shared pieces of the quadrotor SMC suite: typed values, airframes, the mixer, config."""
