"""Does twin-aware decoding (mbw.codecs.heatmaps.decode_twins) or the swap correction fix the detector's left/right errors?

    python benchmarks/twin_decode.py CKPT RUN SCENE ITERATION
"""
import sys
import time

import numpy as np
import torch

from mbw.bootstrap.stages import correct_swaps
from mbw.boxes import box_diagonal
from mbw.datamodules import MBWZooDataModule
from mbw.inference import predict_keypoints
from mbw.io.ground_truth import load_ground_truth
from mbw.labels import LabelSet
from mbw.models.detector import load_detector
from mbw.sequence import all_samples
from mbw.skeleton import Skeleton
from mbw.swaps import SwapConfig

ckpt, run, scene, it = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
torch.set_num_threads(1)
lab = LabelSet.load(f"{run}/iterations/iter_{it:02d}/labels.npz")
gt = load_ground_truth(f"{scene}/ground_truth.npz"); sk = Skeleton.load(f"{scene}/skeleton.json")
dm = MBWZooDataModule(root=scene); dm.setup("fit"); seq = dm.sequence
model = load_detector(ckpt, sk)
Wt = gt.W[:seq.num_frames]; diag = box_diagonal(Wt)[..., None]; perm = sk.flip_permutation()
man = lab.manual; Wm = np.where(man[..., None, None], lab.W, np.nan)
pairs = np.array(sk.pairs)
def report(name, W):
    err0 = np.linalg.norm(W - Wt, axis=-1) / diag; twin = np.linalg.norm(W - Wt[:, :, perm], axis=-1) / diag
    auto = ~man[..., None] & np.isfinite(err0)
    wrong = auto & (err0 > .05); swap = wrong & (twin <= .05)
    ex = same = 0
    for x, y in ((pairs[:, 0], pairs[:, 1]), (pairs[:, 1], pairs[:, 0])):
        ex += (swap[:, :, x] & swap[:, :, y]).sum(); same += (swap[:, :, x] & (err0[:, :, y] <= .05)).sum()
    auc = np.mean([(err0[auto] <= t).mean() for t in np.linspace(0, .2, 41)])
    print(f"{name:28s} wrong {wrong.sum()/auto.sum():.3f}  at-twin {swap.sum()}  exchanged-pairs {ex}  both-on-one-limb {same}  PCK AUC (auto) {auc:.4f}", flush=True)
    return W
for td in (False, True):
    model.hparams["twin_decode"] = td
    t = time.process_time()
    W, conf = predict_keypoints(model, seq, all_samples(seq.num_frames, seq.num_views), lab.box, batch_size=64, progress=False)
    print("predict cpu", round(time.process_time() - t, 1))
    report(f"twin_decode={td}", W)
    Wc, exm = correct_swaps(W, man, Wm, sk, SwapConfig())
    report(f"  + swap correction ({exm.sum()})", Wc)
from mbw.swaps import affine_residual, fit_affine_views

model.hparams["twin_decode"] = False
W, conf = predict_keypoints(model, seq, all_samples(seq.num_frames, seq.num_views), lab.box, batch_size=64, progress=False)
W0 = np.where(man[..., None, None], Wm, W)
views = fit_affine_views(W0)
r = affine_residual(W0, views)
err0 = np.linalg.norm(W - Wt, axis=-1) / diag; twin = np.linalg.norm(W - Wt[:, :, perm], axis=-1) / diag
ok = err0 <= .05
print("clean-joint residual median", np.nanmedian(r[ok.all(1)]), "q90", np.nanpercentile(r[ok.all(1)], 90))
rows = []
for a, b in sk.pairs:
    for v in range(W.shape[1]):
        exch = (twin[:, v, a] <= .05) & (twin[:, v, b] <= .05) & (err0[:, v, a] > .05) & ~man[:, v]
        for t in np.nonzero(exch)[0]:
            Ws = W0.copy(); Ws[t, v, a], Ws[t, v, b] = W0[t, v, b], W0[t, v, a]
            rs = affine_residual(Ws[t:t+1], type(views)(views.basis[t:t+1], views.scale))
            other_ok = ok[t, 1 - v, a] and ok[t, 1 - v, b]
            rows.append((r[t, [a, b]].mean(), rs[0, [a, b]].mean(), other_ok))
rows = np.array(rows)
print("exchanged pairs:", len(rows), "other view right:", rows[:, 2].mean())
print("residual before median", np.median(rows[:, 0]), "after exchange median", np.median(rows[:, 1]), "share with after < before - 0.02:", np.mean(rows[:, 1] < rows[:, 0] - .02))
