"""Robot descriptions: robots/<name>.yaml (facts with sources) and the URDFs in robots/urdf/."""
from robots.description import (RobotDescription, RobotDescriptionError, available_descriptions,
                                load_robot_description)

__all__ = ["RobotDescription", "RobotDescriptionError", "available_descriptions", "load_robot_description"]
