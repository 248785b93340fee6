"""Device interfaces that the simulated and a real rig both implement: the arm with its gripper
(`devices.arm.ArmDriver`), its safety envelope (`devices.envelope`), the cameras (`devices.camera.Camera`), the microphone array
(`devices.microphones.MicArray`), the optional simulator-only truth (`devices.ground_truth.GroundTruth`), the rig that
groups them and drops as a command (`devices.rig.Rig`), the real sensors (`devices.rtsp_camera`,
`devices.sounddevice_mics`) and their errors. Vendor SDKs are imported only inside their drivers; nothing here imports
the simulator."""
