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
import json, sys, math
import numpy as np, onnxruntime as ort
from PIL import Image
model, folder = sys.argv[1], sys.argv[2]
labels = json.load(open(f'{folder}/boxes.json'))
sess = ort.InferenceSession(model, providers=['CPUExecutionProvider']); inp = sess.get_inputs()[0].name
S = 8.0
def sig(x): return 1/(1+np.exp(-x))
def iou(a, b):
    ix = max(0, min(a[2], b[2]) - max(a[0], b[0])); iy = max(0, min(a[3], b[3]) - max(a[1], b[1]))
    u = (a[2]-a[0])*(a[3]-a[1]) + (b[2]-b[0])*(b[3]-b[1]) - ix*iy
    return ix*iy/u if u > 0 else 0
def peaks(out, k, ox, oy, min_score):
    """boxes in frame px: input px x k + offset"""
    _, gh, gw = out.shape; found = []
    for side in range(2):
        m = out[side]
        for gy in range(gh):
            for gx in range(gw):
                v = m[gy, gx]
                if sig(v) < min_score: continue
                if v < m[max(0,gy-1):gy+2, max(0,gx-1):gx+2].max(): continue
                w = math.exp(np.clip(out[2,gy,gx],-4,6))*S*k; h = math.exp(np.clip(out[3,gy,gx],-4,6))*S*k
                cx = (gx+.5+out[4,gy,gx])*S*k - .5*k + ox; cy = (gy+.5+out[5,gy,gx])*S*k - .5*k + oy
                found.append((float(sig(v)), side, [cx-w/2, cy-h/2, cx+w/2, cy+h/2]))
    found.sort(key=lambda d: -d[0]); keep = []
    for d in found:
        if any(kk[1] != d[1] and iou(kk[2], d[2]) > 0.3 for kk in keep): continue
        keep.append(d)
        if len(keep) == 4: break
    return keep
def run(im, box=None):
    x = np.asarray(im.resize((192, 144), Image.BOX, box=box), dtype=np.float32) / 255.0
    return sess.run(None, {inp: ((x - 0.5) / 0.25).transpose(2, 0, 1)[None]})[0][0]
ZS = [float(z) for z in (sys.argv[3] if len(sys.argv) > 3 else '2,3,4,5').split(',')]
# Enough grey around the frame for a crop 5x a frame-wide box.
P = 1200
res = {v: [] for v in ['base'] + [f'z{z}' for z in ZS] + [f'z{z}avg' for z in ZS]}
for i, lab in enumerate(labels):
    im = Image.open(f"{folder}/{lab['file']}").convert('RGB')
    if i % 2 == 1:
        im = im.transpose(Image.FLIP_LEFT_RIGHT)
        hands = [dict(h, x0=320-h['x1'], x1=320-h['x0'], left=not h['left']) for h in lab['hands']]
    else: hands = lab['hands']
    pad = Image.new('RGB', (320+2*P, 240+2*P), (128,128,128)); pad.paste(im, (P, P))
    base = peaks(run(im), 320/192, 0, 0, 0.4)
    sets = {'base': base}
    for z in ZS:
        ref, avg = [], []
        for (s, side, b) in base:
            cx, cy = (b[0]+b[2])/2, (b[1]+b[3])/2; W = z*max(b[2]-b[0], (b[3]-b[1])*4/3); H = W*0.75
            x0, y0 = cx-W/2, cy-H/2
            d2 = peaks(run(pad, (x0+P, y0+P, x0+W+P, y0+H+P)), W/192, x0, y0, 0.1)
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
