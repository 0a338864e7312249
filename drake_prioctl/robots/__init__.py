"""Robot descriptions: what `robot:` names (a shipped name or a path), read, checked against the
model file and added to a plant.

- `description`: the `RobotDescription` dataclass, shipped names, YAML reading, field checks;
- `model_text`: the model file's text with meshes resolved and STL/DAE collision meshes
  converted to OBJ in a cache;
- `checks`: what Drake's parser would not refuse (inertias, actuator names), from the XML;
- `loader`: parse into a plant, weld the base and the locked joints, actuators, frames;
- `resolve`: `get_robot` (resolved and checked, cached) and `add_robot`;
- `describe`: the text of `drake-prioctl robot describe`.

The shipped descriptions are the YAML files of this folder. Nothing here is a system: both the
controller and the world read it.
"""
