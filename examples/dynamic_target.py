"""The main demo: APVS + DT²C tracks the paper's dynamic target (Sec. VI-B) with the
rendered eye-in-hand camera.

    python examples/dynamic_target.py [--camera projected] [--renderer gl] [--meshcat]
        [--out DIR]

Prints the run's summary and saves, in ``out/dynamic_target_demo/``: ``playback.html`` (the
Meshcat recording: open it in a browser, use the Animation panel), ``run.png`` (top-view
paths, e_p* and yaw error against time, like the paper's Fig. 5), ``summary.json`` and
``timeseries.npz``.
"""

import sys

from dt2c_drake.commands.run import example_main

if __name__ == "__main__":
    sys.exit(example_main("dynamic_target", "apvs+dt2c", sys.argv[1:]))
