"""The control layer: how controllers drive the core's externally controlled vehicles.

- `external`: the observation row of an external vehicle (`OBS_FIELDS`, float64 SI) and the
  kernels that gather rows and apply requested accelerations;
- `simulator`: `ControlledSimulator`, the core's `BatchSimulator` driven by a batched controller;
- `policy`: SB3-style policies as controllers (`PolicyController`, `as_controller`);
- `observation`: the env's observation layout (scales, bounds) built from the rows;
- `episode`: the env's ego episodes in one kernel call per step;
- `reward`: the ego's reward terms and the one time-headway definition.

Imports the core only (numpy + numba), never gymnasium, matplotlib or torch.
"""
