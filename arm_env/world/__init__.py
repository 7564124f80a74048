"""The arm's world: maps, distance fields, collision (the continuous-collision engine and its
compiled kernel), the batched simulator, motions and the per-arm reference step."""
