"""Estimator service: optical rays, weighted least-squares trajectory, catch point and time."""
