"""Controllers: learnt models closing the loop on a robot (a pybullet world, or hardware)."""
