"""pmpc-offboard: PX4/MAVLink offboard control with the NN-based Parallel MPC of Qi et al. 2023."""

__version__ = "0.1.0"
