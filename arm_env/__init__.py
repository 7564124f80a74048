"""arm_env: a torch-native, batched simulator of an n-segment planar arm in a grid-world."""
