"""Pure numerics of the controller: ARX model, RLS estimator (Eqs. 23-28), MPC (Eqs. 29-43)."""
