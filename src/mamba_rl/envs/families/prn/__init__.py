"""PRN (Point Robot Navigation): find a hidden goal on the upper half circle, then return to it."""
