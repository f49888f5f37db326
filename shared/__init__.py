"""What the operator station and the robot site share: wire protocol, keys, Zenoh session set-up,
configuration loading and small geometry helpers. Neither side imports the other."""
