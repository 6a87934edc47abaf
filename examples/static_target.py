"""APVS + DT²C reaches the paper's static target (Sec. VI-A) with the rendered camera.

    python examples/static_target.py [--camera projected] [--renderer gl] [--meshcat]
        [--out DIR]

Prints the run's summary and saves, in ``out/static_target_demo/``, the Meshcat playback
(``playback.html``), ``run.png`` (like the paper's Fig. 3), ``summary.json`` and
``timeseries.npz``.
"""

import sys

from dt2c_drake.commands.run import example_main

if __name__ == "__main__":
    sys.exit(example_main("static_target", "apvs+dt2c", sys.argv[1:]))
