"""A first study from Python: run it, read its tables with pandas, and read one run's recording.

    python docs/examples/first_study.py [RESULTS]      # default: results/

The study is the demo's (studies/demo.toml: the Fig. 8 contact-loss set, four initial offsets),
shortened to 20 ms a run so that it takes seconds.
"""

import sys

import pipeline

results = sys.argv[1] if len(sys.argv) > 1 else "results"

# 1. a study file, with two values overridden as `pipeline run --set` would
study = pipeline.load_study("studies/demo.toml", set={"transient.t_end": 0.02, "transient.lyapunov": False})

# 2. run it: the runs the run store lacks are computed, the tables published, the figures drawn
result = pipeline.run(study, results=results, workers=2, progress=False)
print(f"{study.name}: {result.summary}; tables {sorted(result.tables)}")

# 3. the tables: one row per transient run, keyed by run_id and the parameters
res = pipeline.open_results(study.name, results=results)
tr = res.transient
print(tr[["run_id", "init_x2", "motion", "n_separations", "separation_fraction"]].to_string(index=False))

# 4. the run that separated most, and its recording's samples as a DataFrame
run_id = tr.sort_values("separation_fraction").run_id.iloc[-1]
samples = res.recording(run_id)
lost = samples[samples.in_contact == 0]
print(
    f"run {run_id}: {len(samples)} samples, separated for {len(lost)} of them; "
    f"largest gap {-samples.d_r.min() * 1e6:.1f} um"
)
