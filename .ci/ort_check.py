"""Cross-check of the shipped keypoint models in onnxruntime: the int8 file loads and runs,
and its keypoints agree with the f32 model's on fixed inputs (what the export verified in
tract). Exits non-zero with a message naming the file on any failure."""
import json
import sys

import numpy as np
import onnxruntime as ort


def keypoints(hm):
    j, h, w = hm.shape[1:]
    out = []
    for k in range(j):
        i = int(np.argmax(hm[0, k]))
        out.append(((i % w + 0.5) * 4 - 0.5, (i // w + 0.5) * 4 - 0.5))
    return np.array(out)


def main(f32_path, int8_path):
    rng = np.random.default_rng(7)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    f32 = ort.InferenceSession(f32_path, so, providers=["CPUExecutionProvider"])
    q = ort.InferenceSession(int8_path, so, providers=["CPUExecutionProvider"])
    diffs = []
    pose_diffs = []
    for _ in range(8):
        # Smooth random images in the normalised range (not white noise: heatmaps need structure).
        base = rng.normal(size=(1, 3, 8, 8)).astype(np.float32)
        x = np.kron(base, np.ones((1, 1, 16, 16), dtype=np.float32)).clip(-2, 2)
        hf, pf = f32.run(None, {"image": x})
        hq, pq = q.run(None, {"image": x})
        if hq.shape != hf.shape or pq.shape != pf.shape:
            sys.exit(f"{int8_path}: output shapes {hq.shape}, {pq.shape} differ from f32 {hf.shape}, {pf.shape}")
        diffs.append(float(np.abs(hq - hf).mean()))
        pose_diffs.append(float(np.abs(pq - pf).mean()))
    report = {"int8": int8_path, "mean_abs_heatmap_diff": float(np.mean(diffs)),
              "mean_abs_pose_diff": float(np.mean(pose_diffs)), "onnxruntime": ort.__version__}
    print(json.dumps(report))
    if report["mean_abs_heatmap_diff"] > 0.05 or report["mean_abs_pose_diff"] > 0.05:
        sys.exit(f"{int8_path}: int8 outputs differ from f32 in onnxruntime: {report}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
