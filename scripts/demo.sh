#!/usr/bin/env bash
# Set up (.venv, install) and run the main job.
source "$(dirname "${BASH_SOURCE[0]}")/_setup.sh"
exec .venv/bin/fjrc-sim --demo "$@"
