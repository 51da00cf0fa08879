"""The MuJoCo physics engine of the simulator (issue 17): scenes, environment, tactile optics."""
