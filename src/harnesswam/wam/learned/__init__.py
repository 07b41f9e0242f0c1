"""A small learned visuomotor WAM (torch, extra ``train``): `model` (the network), `data` (behaviour-cloning samples
from a LeRobot v3 dataset), `train` (`harnesswam train-wam`), `checkpoint` and `policy` (`LearnedWAM`, the WAM
protocol over a checkpoint). It reads only observations (two views, q, u), never simulator state."""
