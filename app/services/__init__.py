"""Use cases: the only layer that commits transactions and touches the database and files together."""
