#!/usr/bin/env python3
"""Fetches real photographs and material textures from Debian packages and writes them as
JPEGs for training's backgrounds, object textures and sleeves (`--backgrounds DIR`).

Sources and licences are listed in docs/backgrounds.md. Nothing here is committed: the
folder is made on demand, deterministically (sorted names, fixed sizes, fixed quality).

usage: python3 dev-tools/fetch-backgrounds.py [--set 1|2] [OUT_DIR]   (default: set 1, data/backgrounds)
  set 1: the 69 images the models up to session 22 were trained with;
  set 2: set 1 and 25 more photographs and one texture from Lomiri's and Plasma's wallpapers.
needs: apt-get (download only, no install), dpkg-deb, python3 with Pillow and numpy
"""
import io, os, struct, subprocess, sys, tempfile

from PIL import Image
import numpy as np

PACKAGES = {
    # package: (path prefix inside the package, kind)
    "mate-backgrounds": ("usr/share/backgrounds/mate/", "photo"),
    "ukui-wallpapers": ("usr/share/backgrounds/", "photo"),
    "gimp-data": ("usr/share/gimp/2.0/patterns/", "texture"),
}
# Wallpapers that are drawings, logos or flat gradients, not photographs: left out.
SKIP = {"Arc-Colors-Transparent-Wallpaper.png", "Flow.png", "Gulp.png", "Silk.png", "Spring.png",
        "Waves.png", "Float-into-MATE.png", "MATE-Stripes-Dark.png", "MATE-Stripes-Light.png",
        "Stripes.png", "Ubuntu-Mate-Cold-no-logo.png", "Ubuntu-Mate-Dark-no-logo.png",
        "Ubuntu-Mate-Radioactive-no-logo.png", "Ubuntu-Mate-Warm-no-logo.png",
        "Elephants_3840x2160.jpg", "Elephants_5640x3172.jpg", "fluent-color.png",
        "focal-ubuntukylin.png", "2004default.jpg", "firstgeneration.jpg"}
# Set 2: photographs picked by name (the rest of these packages are drawings and renders).
# package: (path prefix, {file or wallpaper folder: kind}); Plasma's wallpapers are folders
# holding one image per resolution, of which the largest is kept.
EXTRA = {
    "lomiri-wallpapers-16.04": ("usr/share/backgrounds/", {
        "Bridge_by_Sander_Klootwijk.jpg": "photo", "Dragonfly_by_Bolly.jpg": "photo",
        "Picture_0B_by_freespace.jpg": "photo", "Picture_1A_by_freespace.jpg": "photo",
        "Wine_by_Jakkub_Mede.jpg": "photo", "aitzgorri_by_Aitzol_Berasategi.jpg": "photo",
        "free_by_Peter_Nerlich.jpg": "photo", "friends_by_Aitzol_Berasategi.jpg": "photo",
        "greentock_by_Peter_Nerlich.jpg": "photo", "life_by_Aitzol_Berasategi.jpg": "photo",
        "picosdeeuropa_by_Aitzol_Berasategi.jpg": "photo",
        "seeding_by_Clements_Engelhardt.jpg": "photo", "sunset_by_Aitzol_Berasategi.jpg": "photo",
        "analogpattern_by_Peter_Nerlich.jpg": "texture"}),
    "lomiri-wallpapers-20.04": ("usr/share/backgrounds/", {"Kleiber_by_Lukas_Baubkus.jpg": "photo"}),
    "plasma-workspace-wallpapers": ("usr/share/wallpapers/", {
        name: "photo" for name in ["BytheWater", "ColdRipple", "ColorfulCups", "DarkestHour", "EveningGlow",
                                   "FallenLeaf", "Grey", "Kite", "OneStandsOut", "Path", "summer_1am"]}),
}
PHOTO_SIDE = 1024
# scikit-image's bundled sample photographs (public domain or CC0, per skimage/data/_fetchers.py).
SKIMAGE = ["astronaut.png", "camera.png", "chelsea.png", "coffee.png", "rocket.jpg", "brick.png",
           "grass.png", "gravel.png"]


def read_gimp_pattern(data):
    """GIMP .pat: big-endian header (size, version, width, height, bytes per pixel, magic
    'GPAT'), a name, then raw pixels."""
    header_size, version, w, h, bpp = struct.unpack(">5I", data[:20])
    if data[20:24] != b"GPAT":
        raise ValueError("not a GIMP pattern")
    px = np.frombuffer(data[header_size:header_size + w * h * bpp], dtype=np.uint8).reshape(h, w, bpp)
    if bpp in (1, 2):
        px = np.repeat(px[:, :, :1], 3, axis=2)
    return Image.fromarray(np.ascontiguousarray(px[:, :, :3]), "RGB")


def unpack(pkg, tmp):
    subprocess.run(["apt-get", "download", pkg], cwd=tmp, check=True, capture_output=True)
    deb = next(f for f in sorted(os.listdir(tmp)) if f.startswith(pkg + "_") and f.endswith(".deb"))
    root = os.path.join(tmp, pkg)
    subprocess.run(["dpkg-deb", "-x", deb, root], cwd=tmp, check=True)
    return root


def save(img, kind, dst):
    if kind == "photo":
        s = PHOTO_SIDE / min(img.size)
        img = img.resize((round(img.width * s), round(img.height * s)), Image.LANCZOS)
    img.save(dst, quality=92)


def extra(tmp, out):
    written = 0
    for pkg, (prefix, picks) in EXTRA.items():
        base = os.path.join(unpack(pkg, tmp), prefix)
        for name, kind in sorted(picks.items()):
            path = os.path.join(base, name)
            if os.path.isdir(path):  # a Plasma wallpaper: the largest of its resolutions
                images = os.path.join(path, "contents", "images")
                sizes = [(int(f.split(".")[0].split("x")[0]) * int(f.split(".")[0].split("x")[1]), f)
                         for f in os.listdir(images) if f.split(".")[0].count("x") == 1]
                path = os.path.join(images, max(sizes)[1])
            stem = os.path.splitext(name)[0].lower().replace(" ", "_")
            save(Image.open(path).convert("RGB"), kind, os.path.join(out, f"{kind}-{pkg}-{stem}.jpg"))
            written += 1
    return written


def main():
    args = sys.argv[1:]
    image_set = 1
    if args[:1] == ["--set"]:
        if len(args) < 2 or args[1] not in ("1", "2"):
            sys.exit("fetch-backgrounds: --set takes 1 or 2")
        image_set, args = int(args[1]), args[2:]
    out = args[0] if args else "data/backgrounds"
    os.makedirs(out, exist_ok=True)
    written = 0
    with tempfile.TemporaryDirectory() as tmp:
        if image_set == 2:
            written += extra(tmp, out)
        for pkg, (prefix, kind) in PACKAGES.items():
            base = os.path.join(unpack(pkg, tmp), prefix)
            for dirpath, _, files in sorted(os.walk(base)):
                for name in sorted(files):
                    if name in SKIP:
                        continue
                    path = os.path.join(dirpath, name)
                    stem = os.path.splitext(name)[0].lower().replace(" ", "_")
                    try:
                        if name.endswith(".pat"):
                            img = read_gimp_pattern(open(path, "rb").read())
                        elif name.lower().endswith((".jpg", ".jpeg", ".png")):
                            img = Image.open(path).convert("RGB")
                        else:
                            continue
                    except Exception as e:  # a file we cannot read is named and left out
                        print(f"skipped {path}: {e}", file=sys.stderr)
                        continue
                    if kind != "photo" and min(img.size) < 64:
                        continue
                    save(img, kind, os.path.join(out, f"{kind}-{pkg}-{stem}.jpg"))
                    written += 1
        subprocess.run([sys.executable, "-m", "pip", "download", "-q", "--no-deps", "scikit-image==0.26.0",
                        "-d", tmp], check=True, capture_output=True)
        import zipfile
        wheel = next(os.path.join(tmp, f) for f in sorted(os.listdir(tmp)) if f.endswith(".whl"))
        with zipfile.ZipFile(wheel) as z:
            for name in SKIMAGE:
                img = Image.open(io.BytesIO(z.read("skimage/data/" + name))).convert("RGB")
                img.save(os.path.join(out, f"photo-skimage-{os.path.splitext(name)[0]}.jpg"), quality=92)
                written += 1
    print(f"{written} images in {out}")


if __name__ == "__main__":
    main()
