"""A model's first fit in a process runs on one OpenMP thread, like every later fit."""

from __future__ import annotations

import json
import subprocess
import sys

_SCRIPT = """
import json
import numpy as np
from threadpoolctl import threadpool_info
import revertive.models.hmm as hmm_module
from revertive.models import make_model

seen = []
make_class = hmm_module._floored_hmmlearn_class

def recording_class():
    cls = make_class()  # imports hmmlearn, hence k-means, if not yet imported
    import sklearn.cluster._kmeans as kmeans_module
    original = kmeans_module.KMeans.fit
    if not hasattr(original, "recording"):
        def recording_fit(self, *args, **kwargs):
            seen.append([lib["num_threads"] for lib in threadpool_info()
                         if lib["user_api"] == "openmp"])
            return original(self, *args, **kwargs)
        recording_fit.recording = True
        kmeans_module.KMeans.fit = recording_fit
    return cls

hmm_module._floored_hmmlearn_class = recording_class
X = np.random.default_rng(0).normal(size=(600, 13))
fits = [make_model("hmm", n_states=3, random_state=1).fit(X) for _ in range(2)]
same = all(np.array_equal(getattr(fits[0], k), getattr(fits[1], k)) for k in ("means_", "covars_"))
print(json.dumps({"threads": seen, "same": same}))
"""


def test_the_first_fit_is_limited_to_one_openmp_thread_like_the_next():
    # a fresh interpreter: k-means' OpenMP runtime is not loaded before the first fit, which is
    # where a thread limit set too early missed it (the first fit of each worker rounded otherwise)
    env = {"OMP_NUM_THREADS": "2", "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", _SCRIPT], capture_output=True, text=True,
                         env={**env, "PYTHONPATH": ":".join(sys.path)}, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["threads"] and all(t and set(t) == {1} for t in result["threads"])
    assert result["same"]
