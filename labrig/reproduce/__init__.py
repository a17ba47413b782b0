"""`labrig reproduce` (issue 17): the paper's cases regenerated on the simulated rig."""
