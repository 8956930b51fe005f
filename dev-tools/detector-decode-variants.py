#!/usr/bin/env python3
"""Other ways to read a box off the detector's output, scored offline (docs/detector.md,
"The take-up score at 0.4").

    egograsp-host detector render --out DIR --count 600 --seed 4242 --backgrounds data/backgrounds --held-out
    python3 dev-tools/detector-decode-variants.py models/detector-f32.onnx DIR

Runs the f32 (or int8) file with onnxruntime (`pip install onnxruntime`; a measurement tool,
not a dependency of either program) on the rendered JPEG frames, every second one mirrored as
`detector eval --synthetic` does, box-averaged to 192x144 as the device does, and prints the
recall at IoU 0.5 and 0.3 at the scores 0.5 / 0.4 / 0.3 of four decodes:
- `base`: the device's (`egograsp::detector::decode`): size and offset at the peak cell;
- `avg`: size and centre averaged over the peak's 3x3 cells, weighted by heat^4, each
  neighbour's centre from its own cell;
- `avgc`: the same for the centre only, the size from the peak;
- `heat`: the centre halfway between the regressed one and the heat's 3x3 centroid.
JPEG and PIL's box filter make the figures differ from `detector eval` by a point or two;
the variants are compared with each other on the same frames.
"""
import sys, math
import numpy as np, onnxruntime as ort
from detector_offline import FRAME_W, INPUT_W, STRIDE as S, frames, iou, keep_strongest, model_input, sig, to_frame
model, folder = sys.argv[1], sys.argv[2]
sess = ort.InferenceSession(model, providers=['CPUExecutionProvider'])
inp = sess.get_inputs()[0].name
K = FRAME_W / INPUT_W  # frame pixels per input pixel
def boxes(out, variant, min_score=0.3):
    _, gh, gw = out.shape
    found = []
    for side in range(2):
        m = out[side]
        for gy in range(gh):
            for gx in range(gw):
                v = m[gy, gx]
                if sig(v) < min_score: continue
                nb = m[max(0,gy-1):gy+2, max(0,gx-1):gx+2]
                if v < nb.max(): continue
                lw, lh = np.clip(out[2, gy, gx], -4, 6), np.clip(out[3, gy, gx], -4, 6)
                cx = (gx + .5 + out[4, gy, gx]); cy = (gy + .5 + out[5, gy, gx])
                if variant in ('avg', 'avgc'):
                    ws = 0; acc = np.zeros(4)
                    for ny in range(max(0,gy-1), min(gh,gy+2)):
                        for nx in range(max(0,gx-1), min(gw,gx+2)):
                            w = sig(m[ny, nx]) ** 4
                            acc += w * np.array([out[2,ny,nx], out[3,ny,nx], nx+.5+out[4,ny,nx], ny+.5+out[5,ny,nx]])
                            ws += w
                    acc /= ws
                    if variant == 'avg': lw, lh = np.clip(acc[0], -4, 6), np.clip(acc[1], -4, 6)
                    cx, cy = acc[2], acc[3]
                if variant == 'heat':
                    # the centre from the heat's 3x3 centroid, the size from the peak
                    ws = 0; ax = ay = 0
                    for ny in range(max(0,gy-1), min(gh,gy+2)):
                        for nx in range(max(0,gx-1), min(gw,gx+2)):
                            w = sig(m[ny, nx]) ** 4; ax += w*(nx+.5); ay += w*(ny+.5); ws += w
                    cx, cy = 0.5*cx + 0.5*ax/ws, 0.5*cy + 0.5*ay/ws
                w = math.exp(lw) * S * K; h = math.exp(lh) * S * K
                fx, fy = to_frame(cx * S, cy * S, K)
                found.append((float(sig(v)), side, [fx-w/2, fy-h/2, fx+w/2, fy+h/2]))
    return keep_strongest(found)
variants = ['base', 'avg', 'avgc', 'heat']
res = {v: [] for v in variants}
for im, hands in frames(folder):
    out = sess.run(None, {inp: model_input(im)})[0][0]
    for v in variants:
        dets = boxes(out, v)
        for h in hands:
            if h['ignore']: continue
            hb = [h['x0'], h['y0'], h['x1'], h['y1']]
            s50 = max([d[0] for d in dets if iou(d[2], hb) >= 0.5], default=0)
            s30 = max([d[0] for d in dets if iou(d[2], hb) >= 0.3], default=0)
            best = max([iou(d[2], hb) for d in dets if d[0] >= 0.4], default=0)
            res[v].append((s50, s30, best))
for v in variants:
    r = np.array(res[v])
    print(v, len(r), ' '.join(f"@{t}: R50 {np.mean(r[:,0]>=t):.3f} R30 {np.mean(r[:,1]>=t):.3f}" for t in (0.5, 0.4, 0.3)), f"meanIoU@0.4 {r[:,2][r[:,2]>=0.5].mean():.3f}")
