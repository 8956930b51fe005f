#!/usr/bin/env python3
"""Rewrites every k x k QLinearConv of an int8 ONNX file as Pad + k*k Slice + Concat + a 1x1
QLinearConv (the patch copy done by ONNX ops instead of tract's eager Im2col), and checks
with onnxruntime that the outputs are bit-identical. A measurement tool for docs/speed.md
("Replacing tract's im2col by graph ops"), not part of any program; needs `pip install onnx
onnxruntime`.

    python3 dev-tools/int8-patch-copy-rewrite.py models/detector-int8.onnx /tmp/det-patches.onnx

Then copy the card beside it (with "file" and "name" changed) and time both with
`taskset -c 0 target/release/egograsp bench --models A.onnx,B.onnx --rounds 3`.
"""
import sys

import numpy as np
import onnx
import onnxruntime as ort
from onnx import helper, numpy_helper


def rewrite(src, dst):
    m = onnx.load(src)
    g = m.graph
    inits = {t.name: t for t in g.initializer}
    inferred = onnx.shape_inference.infer_shapes(m).graph
    shapes = {vi.name: [d.dim_value for d in vi.type.tensor_type.shape.dim]
              for vi in list(inferred.value_info) + list(inferred.input) + list(inferred.output)}
    nodes, new_inits, used = [], [], set()
    count = 0

    def const(name, arr):
        new_inits.append(numpy_helper.from_array(arr, name))
        return name

    for n in g.node:
        attrs = {a.name: helper.get_attribute_value(a) for a in n.attribute}
        ks = list(attrs.get("kernel_shape", [1, 1]))
        if n.op_type != "QLinearConv" or ks == [1, 1] or attrs.get("group", 1) != 1:
            nodes.append(n)
            continue
        count += 1
        x, xs, xz, w, ws, wz, ys, yz = n.input[:8]
        b = n.input[8] if len(n.input) > 8 else None
        kh, kw = ks
        sh, sw = attrs.get("strides", [1, 1])
        pads = attrs.get("pads", [0, 0, 0, 0])
        _, c, h, wd = shapes[x]
        ho = (h + pads[0] + pads[2] - kh) // sh + 1
        wo = (wd + pads[1] + pads[3] - kw) // sw + 1
        p = f"patches{count}_"
        xp = x
        if any(pads):
            zp = numpy_helper.to_array(inits[xz])
            const(p + "pads", np.array([0, 0, pads[0], pads[1], 0, 0, pads[2], pads[3]], dtype=np.int64))
            const(p + "pad_value", zp.reshape(()))
            nodes.append(helper.make_node("Pad", [x, p + "pads", p + "pad_value"], [p + "padded"], mode="constant"))
            xp = p + "padded"
        taps = []
        for dy in range(kh):
            for dx in range(kw):
                t = f"{p}tap{dy}{dx}"
                const(t + "_starts", np.array([dy, dx], dtype=np.int64))
                const(t + "_ends", np.array([dy + (ho - 1) * sh + 1, dx + (wo - 1) * sw + 1], dtype=np.int64))
                const(t + "_axes", np.array([2, 3], dtype=np.int64))
                const(t + "_steps", np.array([sh, sw], dtype=np.int64))
                nodes.append(helper.make_node("Slice", [xp, t + "_starts", t + "_ends", t + "_axes", t + "_steps"], [t]))
                taps.append(t)
        nodes.append(helper.make_node("Concat", taps, [p + "taps"], axis=1))
        wa = numpy_helper.to_array(inits[w])  # [out, in, kh, kw] -> [out, (dy, dx, in), 1, 1]
        const(p + "w", np.ascontiguousarray(wa.transpose(0, 2, 3, 1).reshape(wa.shape[0], kh * kw * c, 1, 1)))
        used.add(w)
        inputs = [p + "taps", xs, xz, p + "w", ws, wz, ys, yz] + ([b] if b else [])
        nodes.append(helper.make_node("QLinearConv", inputs, list(n.output), kernel_shape=[1, 1]))
    del g.node[:]
    g.node.extend(nodes)
    kept = [t for t in g.initializer if t.name not in used]
    del g.initializer[:]
    g.initializer.extend(kept + new_inits)
    onnx.checker.check_model(m)
    onnx.save(m, dst)
    return count


def check(a, b):
    sa, sb = ort.InferenceSession(a), ort.InferenceSession(b)
    i = sa.get_inputs()[0]
    x = np.random.default_rng(0).normal(0, 1, [d if isinstance(d, int) else 1 for d in i.shape]).astype(np.float32)
    return [float(np.abs(u - v).max()) for u, v in zip(sa.run(None, {i.name: x}), sb.run(None, {i.name: x}))]


if __name__ == "__main__":
    n = rewrite(sys.argv[1], sys.argv[2])
    print(f"{sys.argv[2]}: {n} convolutions rewritten; max |difference| per output (onnxruntime): {check(sys.argv[1], sys.argv[2])}")
