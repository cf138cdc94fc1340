"""The `harness` command line: argument parsing and dispatch to the run, report and data layers.

Owns nothing but the user's surface: every command turns its arguments into a request for a
layer below (harness.run, harness.report, harness.data) and turns that layer's errors into one
line and exit code 2. May import every harness package; nothing imports it.
"""
