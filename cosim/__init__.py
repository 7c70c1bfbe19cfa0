"""fmpy-based co-simulation master for the exoskeleton test stand.

Layout (after OSP libcosim): config (system + scenario files), components
(one FMU), connections (slot fit, exchange plan), execution (the master
algorithm), observers (recording), manipulators (scenario events), runner
(results directory), metrics, plots, cli.
"""
