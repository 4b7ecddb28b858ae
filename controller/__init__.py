"""Trajectory planning under the crossing criterion, the Python reference of the control laws and
estimators, and the CAN gateway."""
