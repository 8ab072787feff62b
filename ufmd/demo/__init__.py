"""`ufmd demo OUT`: the study end to end on the simulated rig, driven as a lab drives the rig."""
