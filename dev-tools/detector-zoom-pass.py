#!/usr/bin/env python3
"""A second detector pass on a zoomed crop around each box, scored offline (docs/detector.md,
"A heavier box term", session 47): does the box get tighter when the hand is seen larger?

    egograsp-host detector render --out DIR --count 600 --seed 4242 --backgrounds data/backgrounds --held-out
    python3 dev-tools/detector-zoom-pass.py models/detector-f32.onnx DIR [ZOOMS]

onnxruntime (`pip install onnxruntime`; a measurement tool, not a dependency of either program)
on the rendered frames, every second one mirrored and box-averaged to 192x144 as in
dev-tools/detector-decode-variants.py. Every box of score 0.4 or more (the boards' take-up
score) is looked at again: a 4:3 crop centred on it, Z times its longer side wide (grey past
the frame's edge), box-averaged to 192x144, run through the same model; the strongest box of
score 0.1 or more at IoU > 0.3 with the first one replaces it (`zZ`), or is averaged with it
(`zZavg`); none found keeps the first box. The box keeps its first score, so every variant
takes up the same hands, and the recall at IoU 0.5 and 0.3 at 0.4 says how good each box is.
ZOOMS defaults to 2,3,4,5.
"""
import sys, math
import numpy as np, onnxruntime as ort
from PIL import Image
from detector_offline import FRAME_H, FRAME_W, INPUT_W, STRIDE as S, frames, iou, keep_strongest, model_input, sig, to_frame
model, folder = sys.argv[1], sys.argv[2]
sess = ort.InferenceSession(model, providers=['CPUExecutionProvider']); inp = sess.get_inputs()[0].name
def peaks(out, k, origin, min_score):
    """The boxes in frame pixels of an input covering the frame region at `origin` (pixel
    edges), `k` frame pixels per input pixel."""
    _, gh, gw = out.shape; found = []
    for side in range(2):
        m = out[side]
        for gy in range(gh):
            for gx in range(gw):
                v = m[gy, gx]
                if sig(v) < min_score: continue
                if v < m[max(0,gy-1):gy+2, max(0,gx-1):gx+2].max(): continue
                w = math.exp(np.clip(out[2,gy,gx],-4,6))*S*k; h = math.exp(np.clip(out[3,gy,gx],-4,6))*S*k
                cx, cy = to_frame((gx+.5+out[4,gy,gx])*S, (gy+.5+out[5,gy,gx])*S, k, origin)
                found.append((float(sig(v)), side, [cx-w/2, cy-h/2, cx+w/2, cy+h/2]))
    return keep_strongest(found)
def run(im, box=None):
    return sess.run(None, {inp: model_input(im, box)})[0][0]
ZS = [float(z) for z in (sys.argv[3] if len(sys.argv) > 3 else '2,3,4,5').split(',')]
# Enough grey around the frame for a crop 5x a frame-wide box.
P = 1200
res = {v: [] for v in ['base'] + [f'z{z}' for z in ZS] + [f'z{z}avg' for z in ZS]}
for im, hands in frames(folder):
    pad = Image.new('RGB', (FRAME_W+2*P, FRAME_H+2*P), (128,128,128)); pad.paste(im, (P, P))
    base = peaks(run(im), FRAME_W/INPUT_W, (0.0, 0.0), 0.4)
    sets = {'base': base}
    for z in ZS:
        ref, avg = [], []
        for (s, side, b) in base:
            # The box's centre in pixel edges, the crop's corner from it.
            cx, cy = (b[0]+b[2])/2 + .5, (b[1]+b[3])/2 + .5; W = z*max(b[2]-b[0], (b[3]-b[1])*4/3); H = W*0.75
            x0, y0 = cx-W/2, cy-H/2
            d2 = peaks(run(pad, (x0+P, y0+P, x0+W+P, y0+H+P)), W/INPUT_W, (x0, y0), 0.1)
            cand = [d for d in d2 if iou(d[2], b) > 0.3]
            if cand:
                nb = cand[0][2]; ref.append((s, side, nb)); avg.append((s, side, [(p+q)/2 for p, q in zip(nb, b)]))
            else: ref.append((s, side, b)); avg.append((s, side, b))
        sets[f'z{z}'] = ref; sets[f'z{z}avg'] = avg
    for v, dets in sets.items():
        for h in hands:
            if h['ignore']: continue
            hb = [h['x0'], h['y0'], h['x1'], h['y1']]
            res[v].append((max([d[0] for d in dets if iou(d[2], hb) >= 0.5], default=0), max([d[0] for d in dets if iou(d[2], hb) >= 0.3], default=0)))
for v, r in res.items():
    r = np.array(r); print(v, len(r), f"@0.4: R50 {np.mean(r[:,0]>=0.4):.3f} R30 {np.mean(r[:,1]>=0.4):.3f}")
