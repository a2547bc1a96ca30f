"""Every test process runs torch on one thread, as realctl's workers do: with `make test`'s two
processes on two cores, two threads each would oversubscribe and collapse (see the brief)."""

import torch

torch.set_num_threads(1)
