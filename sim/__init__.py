"""Pure numerics of the plant: the six-DOF glider model (Eqs. 1-20) and its environment."""
