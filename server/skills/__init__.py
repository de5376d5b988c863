"""Skills: trajectory generator + feedback controller + termination handler (see :mod:`.base`)."""
