"""Device interfaces that the simulated and a real rig both implement: the arm with its gripper and wrist camera
(`devices.arm.ArmDriver`), its safety envelope (`devices.envelope`) and their errors. Vendor SDKs are imported only
inside their drivers; nothing here imports the simulator."""
