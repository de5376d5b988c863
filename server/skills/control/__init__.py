"""Feedback controllers: the joint torque that makes the arm follow the desired trajectory."""
