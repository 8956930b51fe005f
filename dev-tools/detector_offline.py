"""What the offline detector scripts share (`detector-decode-variants.py`,
`detector-zoom-pass.py`): the frames of `detector render` as `detector eval --synthetic`
sees them, the device's input and the device's coordinates, IoU, and the decode's last step.

Coordinates follow `egograsp::detector::Letterbox`: frame positions are pixel centres (pixel
j at j), input positions pixel edges; a frame is mirrored as `HandBox::mirrored` does it.
"""
import json
import numpy as np
from PIL import Image

FRAME_W, FRAME_H = 320, 240
INPUT_W, INPUT_H = 192, 144
STRIDE = 8.0


def sig(x):
    return 1 / (1 + np.exp(-x))


def iou(a, b):
    ix = max(0, min(a[2], b[2]) - max(a[0], b[0])); iy = max(0, min(a[3], b[3]) - max(a[1], b[1]))
    u = (a[2]-a[0])*(a[3]-a[1]) + (b[2]-b[0])*(b[3]-b[1]) - ix*iy
    return ix*iy/u if u > 0 else 0


def frames(folder):
    """(image, labelled hands) of every frame of `detector render`, every second one mirrored."""
    for i, lab in enumerate(json.load(open(f'{folder}/boxes.json'))):
        im = Image.open(f"{folder}/{lab['file']}").convert('RGB')
        hands = lab['hands']
        if i % 2 == 1:
            im = im.transpose(Image.FLIP_LEFT_RIGHT)
            m = lambda x: FRAME_W - 1 - x
            hands = [dict(h, x0=m(h['x1']), x1=m(h['x0']), left=not h['left']) for h in hands]
        yield im, hands


def model_input(im, box=None):
    """The model's input: `im` (or its region `box`, in PIL's pixel-edge coordinates)
    box-averaged to 192x144, RGB, (v / 255 - 0.5) / 0.25."""
    x = np.asarray(im.resize((INPUT_W, INPUT_H), Image.BOX, box=box), dtype=np.float32) / 255.0
    return ((x - 0.5) / 0.25).transpose(2, 0, 1)[None]


def to_frame(x_in, y_in, px_per_input, origin=(0.0, 0.0)):
    """An input position → a frame pixel-centre position, for an input that covers the frame
    region whose pixel-edge corner is `origin`, `px_per_input` frame pixels per input pixel."""
    return x_in * px_per_input + origin[0] - 0.5, y_in * px_per_input + origin[1] - 0.5


def keep_strongest(found, most=4):
    """`found` = [(score, side, [x0, y0, x1, y1])]: strongest first, a left and a right box at
    IoU > 0.3 one hand (the stronger side wins), at most `most`, as the device's decode."""
    found = sorted(found, key=lambda d: -d[0])
    keep = []
    for d in found:
        if any(k[1] != d[1] and iou(k[2], d[2]) > 0.3 for k in keep):
            continue
        keep.append(d)
        if len(keep) == most:
            break
    return keep
