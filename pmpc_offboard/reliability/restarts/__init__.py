"""Repeated daemon restarts against one flying vehicle (the restart soak), one module per job.

``scenario`` defines the run (kinds, configuration, the daemons' TOML) and the expectations;
``runner.run_restart_soak`` flies it; ``command_tap`` records the commands the simulated vehicle
receives; ``flight_logs`` checks each daemon's flight directory; ``analysis`` judges each daemon
against the expectations (``records``); ``report`` prints the table.
"""
