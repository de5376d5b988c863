"""``vilc duplo``: the thesis's experiment end to end on the simulated Duplo assembly —
kinaesthetic teaching with a virtual operator, impedance-controlled execution, learning, evaluation."""
