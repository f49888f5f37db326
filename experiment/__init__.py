"""The closed-loop experiment, the demo and the benchmarks: the only package that uses both
the operator station and the robot site (each through its public entry points)."""
