"""The embedded MuJoCo tabletop suite."""
