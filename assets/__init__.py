"""The MJCF scenes of the box push. pyproject.toml ships this folder as the subpackage
``dualctrl_sim.assets``, so an installed copy carries them; ``dualctrl_sim.scene`` finds them
with ``importlib.resources`` (README.md beside this file describes the scenes)."""
