# Where scenarios come from (src/ccot/data/source.py): DeepAccident's on-disk format, real or
# simulated. A new source is one module with a class like ccot.data.deepaccident.DeepAccidentSource
# (name, agent, moves, load_errors, for_agent, discover, load) and one file here naming it with
# _target_; select it with `ccot build source=<name> ...` (or `ccot scan source=<name> ...`).
_target_: ccot.data.deepaccident.DeepAccidentSource
loader: ${loader}           # the loader group (configs/loader/default.yaml): agent, velocities, checks
