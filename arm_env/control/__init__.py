"""The arm as a controlled plant: plant and episodes, the local frame of §8.1, the critics'
values and features, and the arm's critics (§8.3)."""
