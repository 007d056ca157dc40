"""Step cost of the contact constraint and cross-validated bandwidths: the same 8 polyflap
validation trials, each configuration in turn in one process (docs/predictor.md).

    MUJOCO_GL=osmesa python benches/contact_step_cost.py
"""
import time

import pushrs
from pushrs import experiments
from pushrs.predictor import PushPredictor

L = pushrs.Dataset.load('/work/cache/val/polyflap-learn100-s1001.npz')
V = pushrs.Dataset(list(pushrs.Dataset.load('/work/cache/val/polyflap-val30-s1002.npz'))[:8])
n_steps = sum(t.n_steps - 1 for t in V)
base = PushPredictor().fit(L)
t = time.time(); lcv = PushPredictor(bandwidth='lcv').fit(L); print('lcv fit s', time.time() - t)
models = {'default': base, 'correct': base.with_config(contact_constraint='correct'),
          'rescore': base.with_config(contact_constraint='rescore'), 'lcv': lcv,
          'lcv+rescore': lcv.with_config(contact_constraint='rescore')}
times = {k: [] for k in models}
for rep in range(1):
    for k, m in models.items():
        r = experiments.evaluate({'poe': m}, V, seed=5, progress=False)['poe']
        times[k].append(1000 * r.seconds / n_steps)
        print(rep, k, round(times[k][-1], 2), 'ms/step', flush=True)
for k, v in times.items():
    print(k, 'min ms/step', round(min(v), 2), 'ratio', round(min(v) / min(times['default']), 2))
