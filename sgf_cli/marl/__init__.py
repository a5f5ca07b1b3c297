"""MAPPO: expert training and the generator inside IRL."""
