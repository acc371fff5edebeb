"""One module per ``tdcr-planner`` sub-command (see :mod:`tdcr_planner.cli`)."""
