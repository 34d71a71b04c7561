"""
The loop benchmark's parts, one job each (the command line is ``tools/loop_benchmark.py``).

- ``figures``: what is measured and the arithmetic on it (windows combined, worst window,
  settling after the loop closed, ratios); pure, no ROS.
- ``measurement``: the processes of one configuration, the /diagnostics they report, CPU and
  memory, the machine.
- ``compute``: the per-sample handlers timed in-process.
- ``report``: the Markdown tables.
"""
