"""The five-bar robot model: parameters, kinematics, dynamics, pinocchio model, reference simulation."""
