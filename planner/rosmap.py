"""ROS map_server maps: the names this module had, now in :mod:`planner.io` (the one loading module)."""

from .io import (
                 DEFAULTS,
                 MAX_YAML_BYTES,
                 MAX_ZIP_BYTES,
                 MAX_ZIP_DIRECTORY,
                 MAX_ZIP_MEMBERS,
                 MODES,
                 ZIP_METHODS,
                 HeadCheck,
                 load_ros_map,
                 load_ros_zip,
                 occupancy_from_image,
                 occupancy_values,
                 parse_map_yaml,
                 read_map_yaml,
                 read_ros_zip,
                 ros_grid,
                 ros_map_grid,
)

__all__ = ["DEFAULTS", "MAX_YAML_BYTES", "MAX_ZIP_BYTES", "MAX_ZIP_DIRECTORY", "MAX_ZIP_MEMBERS", "MODES",
           "ZIP_METHODS", "HeadCheck", "load_ros_map", "load_ros_zip", "occupancy_from_image", "occupancy_values",
           "parse_map_yaml", "read_map_yaml", "read_ros_zip", "ros_grid", "ros_map_grid"]
