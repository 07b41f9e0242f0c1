"""Datasets on disk: the LeRobotDataset v3 layout (writer and reader)."""
