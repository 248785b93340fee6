"""A Kinova Gen3 (with its Robotiq 2F-85) behind `devices.arm.ArmDriver`, through Kinova's `kortex_api`.

`units` holds the pure unit and protocol translations, `api` the lazy import of the SDK, `driver` the driver.
Nothing here imports `kortex_api` until a driver is built, nor the simulator ever.
"""
