"""The limits a model directory is read within: one place for every cap (no torch needed).

A model folder may come from anyone, so reading it is bounded before anything is allocated
(see :mod:`training.weights_file` for the order of the checks). Both backends' formats share
these limits:

| limit | value | what it bounds |
| --- | --- | --- |
| :data:`MAX_SETTINGS_BYTES` | 4 MiB | size of ``policy.json`` |
| :data:`tracking_env.safe_files.MAX_JSON_DEPTH` | 32 | nesting of ``policy.json`` |
| :data:`MAX_WIDTH` | 4,096 | each hidden layer's width; each map side and channel count (RLlib) |
| :data:`MAX_LAYERS` | 16 | hidden layers of each head (SB3 ``net_arch`` per head, RLlib ``hidden``) |
| :data:`MAX_SPACE_ENTRIES` | 16,777,216 | entries of one observation ``Box`` (the map, 8 x 49 x 49 = 19,208 by default) |
| :data:`MAX_PARAMETERS` | 100,000,000 | parameters of the network (400 MB of float32), counted before allocating |
| :data:`MAX_HEADER_BYTES` | 1 MiB | the table of tensors at the start of ``policy.safetensors`` |
| :data:`MAX_WEIGHTS_BYTES` | about 401 MB | size of ``policy.safetensors``: the parameters in float32 and the header |

The shipped models are far inside them: 251,270 parameters, a 1 MB weights file, a 4 kB
``policy.json``.
"""

from __future__ import annotations

#: Largest ``policy.json`` read.
MAX_SETTINGS_BYTES = 4 << 20
#: Largest width of a hidden layer, and (RLlib) of a map side or a channel count.
MAX_WIDTH = 4096
#: Most hidden layers of each head.
MAX_LAYERS = 16
#: Most entries of one ``Box`` space.
MAX_SPACE_ENTRIES = 1 << 24
#: Most parameters of a saved network.
MAX_PARAMETERS = 100_000_000
#: Largest safetensors header.
MAX_HEADER_BYTES = 1 << 20
#: Largest ``policy.safetensors`` read.
MAX_WEIGHTS_BYTES = 4 * MAX_PARAMETERS + MAX_HEADER_BYTES + 8
