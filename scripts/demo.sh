#!/usr/bin/env bash
# Set up (.venv, install) and run the main job: every scenario with every law under the ideal and
# the practical condition (config/conditions/), each run recorded to an MCAP bag, measured on the
# simulator's true state (metrics.json) and plotted; then what each non-ideality of the practical
# condition does alone (the ablation, in the ROS-free closed loop); then the table and figures.
#   ./scripts/demo.sh              both conditions' runs into runs/ (the ideal ones in runs/<scenario>_<law>,
#                                  the practical ones in runs/practical/; finished runs are reused),
#                                  each run's nodes composed in one process, then the ablation: one
#                                  progress bar for the runs, one for the ablation
#   ./scripts/demo.sh --processes  the same with each node a process of its own, as ros2 run starts them
#   ./scripts/demo.sh --quick      one run: nominal plant, the paper's law, four node processes
# Other arguments go to fjrc-report (fjrc-report --help).
source "$(dirname "${BASH_SOURCE[0]}")/_setup.sh"
if [ "${1:-}" = "--quick" ]; then
    shift
    exec fjrc-run --scenario nominal --law ct_hinf --out "runs/quick_$(date +%Y%m%d_%H%M%S)" "$@"
fi
exec fjrc-report --runs runs --conditions ideal practical --ablation "$@"
