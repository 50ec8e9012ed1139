"""The training tests run torch on one thread: small batches gain nothing from more on a
2-core machine, and several threads per test worker oversubscribe the cores."""

import torch

torch.set_num_threads(1)
