"""defonet.planning: safety verdicts and route choice on a grid map (paper §IV-A, §IV-B)."""

from defonet.planning.safety import TURTLEBOT2_CLEARANCE_M, Verdict, assess

__all__ = ["TURTLEBOT2_CLEARANCE_M", "Verdict", "assess"]
