//! Ray casting over analytic primitives: the synthetic rig's renderer.
//!
//! Primitives (spheres, capsules, ellipsoids, capped cylinders, boxes, the textured ArUco
//! cube) are given in the world frame. For each camera they are moved into the camera frame,
//! each is intersected only with the rays of the pixels its projected bounding box covers
//! (a z-buffer), and the nearest hit is shaded Lambert plus ambient (or the realistic style's
//! rich light). A hand whose skin asks for it is drawn as the smooth union of its primitives
//! (`SkinUnion`, sphere-traced where two or more come within reach of a ray). Every pixel's
//! ray is computed once per camera, distortion included, so projection and rendering agree
//! exactly. `trace` (joint visibility, shadows) keeps the plain union: the organic surface is
//! at most a few millimetres outside it.

use std::sync::Arc;

use glam::{DMat3, DVec2, DVec3};

use crate::aruco::ArucoCube;
use crate::camera::Camera;

/// Geometry of a primitive (world frame, mm).
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    Sphere {
        centre: DVec3,
        radius: f64,
    },
    /// Segment `a`–`b` swept by a sphere.
    Capsule {
        a: DVec3,
        b: DVec3,
        radius: f64,
    },
    /// Columns of `axes` are the (orthogonal) semi-axis vectors.
    Ellipsoid {
        centre: DVec3,
        axes: DMat3,
    },
    /// Capped cylinder from `a` to `b`.
    Cylinder {
        a: DVec3,
        b: DVec3,
        radius: f64,
    },
    /// Box: columns of `rotation` are its axes in the world, `half_mm` its half extents.
    Cuboid {
        centre: DVec3,
        rotation: DMat3,
        half_mm: DVec3,
    },
}

/// What a surface looks like.
#[derive(Debug, Clone)]
pub enum Surface {
    Solid([f32; 3]),
    /// Two colours in a 3-D checker of `cell_mm`.
    Checker {
        a: [f32; 3],
        b: [f32; 3],
        cell_mm: f64,
    },
    /// The ArUco cube's printed faces; the primitive is the cube's box. `cube_from_world`
    /// maps world points into the cube's corner frame.
    Aruco {
        cube: Arc<ArucoCube>,
        rotation: DMat3,
        translation_mm: DVec3,
    },
    /// A printed flat calibration board on its box's front face (board frame z = 0);
    /// `rotation`, `translation_mm` map world points into the board's frame.
    Board {
        board: Arc<crate::calib::target::Board>,
        rotation: DMat3,
        translation_mm: DVec3,
    },
    /// Skin with blotches, pores, creases and nails (`crate::synth::look`).
    Skin(Arc<crate::synth::look::SkinLook>),
    /// An image projected onto the surface along `u_axis` and `v_axis` (world, unit), tiled
    /// every `tile_mm`, multiplied by `tint`.
    Texture {
        image: Arc<image::RgbImage>,
        origin_mm: DVec3,
        u_axis: DVec3,
        v_axis: DVec3,
        tile_mm: f64,
        tint: [f32; 3],
    },
}

/// What a pixel shows, for the masks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Label {
    /// Part of the hand (or forearm); `joints` are the joints it is attached to (255 = none).
    Hand {
        joints: [u8; 3],
    },
    Object,
    Cube,
    Scenery,
}

#[derive(Debug, Clone)]
pub struct Primitive {
    pub shape: Shape,
    pub surface: Surface,
    pub label: Label,
}

/// Background of the rays that hit nothing.
#[derive(Debug, Clone)]
pub enum Background {
    /// A flat colour, e.g. the green screen.
    Colour([f32; 3]),
    /// Smooth procedural clutter from a seed.
    Procedural { seed: u64, base: [f32; 3] },
    /// An image stretched over the frame.
    Image(Arc<image::RgbImage>),
}

#[derive(Debug, Clone)]
pub struct Light {
    /// Direction the light travels (world frame).
    pub direction: DVec3,
    pub ambient: f32,
    pub diffuse: f32,
    /// Beyond Lambert: coloured key, fill and ambient light, soft shadows, specular sheen and
    /// wrapped (subsurface-like) diffuse on skin, blended normals where the hand's primitives
    /// meet. `None` is the plain Lambert-plus-ambient shading.
    pub rich: Option<RichLighting>,
}

/// The lighting of the realistic style (`Light::rich`).
#[derive(Debug, Clone)]
pub struct RichLighting {
    pub key_colour: [f32; 3],
    /// Direction the fill light travels (world frame); no shadows.
    pub fill_direction: DVec3,
    pub fill_colour: [f32; 3],
    /// The environment's colour, for the ambient term.
    pub ambient_colour: [f32; 3],
    /// Blinn-Phong strength and exponent.
    pub specular: f32,
    pub shininess: f32,
    /// Wrapped diffuse on skin: light reaches `skin_wrap` past the terminator.
    pub skin_wrap: f32,
    /// Angular radius (rad) of the key light seen from the surface: the penumbra's width.
    pub shadow_softness_rad: f64,
    /// How dark a full shadow is (0: no shadows, 1: only fill and ambient remain).
    pub shadow_strength: f32,
    /// Width (mm) over which the hand's normals blend where primitives meet.
    pub blend_mm: f64,
}

#[derive(Debug, Clone)]
pub struct Scene {
    pub primitives: Vec<Primitive>,
    pub light: Light,
    pub background: Background,
}

/// One rendered view.
#[derive(Debug, Clone)]
pub struct Render {
    pub rgb: image::RgbImage,
    /// 255 where the hand is the nearest surface.
    pub hand_mask: image::GrayImage,
    /// 255 where the object is.
    pub object_mask: image::GrayImage,
    /// Camera-frame z (mm) of the nearest surface, 0 for none.
    pub depth_mm: Vec<f32>,
    /// Index of the nearest primitive, u32::MAX for none.
    pub primitive: Vec<u32>,
}

/// A camera with its per-pixel rays.
#[derive(Debug, Clone)]
pub struct Renderer {
    pub camera: Camera,
    rays: Vec<DVec3>,
    /// `n`: pixels on a colour edge are averaged over `n x n` rays (1: one ray per pixel).
    supersample: u32,
}

/// Camera-frame form of a primitive used while tracing.
#[derive(Debug, Clone)]
enum Local {
    Sphere { c: DVec3, r: f64 },
    Capsule { a: DVec3, b: DVec3, r: f64 },
    Ellipsoid { c: DVec3, inv: DMat3 },
    Cylinder { a: DVec3, b: DVec3, r: f64 },
    Cuboid { c: DVec3, rot_t: DMat3, half: DVec3 },
}

fn to_local(shape: &Shape, rot: DMat3, t: DVec3) -> (Local, DVec3, f64) {
    let m = |p: DVec3| rot * p + t;
    match *shape {
        Shape::Sphere { centre, radius } => (Local::Sphere { c: m(centre), r: radius }, m(centre), radius),
        Shape::Capsule { a, b, radius } => {
            let (a, b) = (m(a), m(b));
            (Local::Capsule { a, b, r: radius }, 0.5 * (a + b), 0.5 * a.distance(b) + radius)
        }
        Shape::Ellipsoid { centre, axes } => {
            let axes_c = rot * axes;
            let bound = axes.x_axis.length().max(axes.y_axis.length()).max(axes.z_axis.length());
            (Local::Ellipsoid { c: m(centre), inv: axes_c.inverse() }, m(centre), bound)
        }
        Shape::Cylinder { a, b, radius } => {
            let (a, b) = (m(a), m(b));
            (
                Local::Cylinder { a, b, r: radius },
                0.5 * (a + b),
                (0.25 * a.distance_squared(b) + radius * radius).sqrt(),
            )
        }
        Shape::Cuboid { centre, rotation, half_mm } => {
            let rc = rot * rotation;
            (Local::Cuboid { c: m(centre), rot_t: rc.transpose(), half: half_mm }, m(centre), half_mm.length())
        }
    }
}

/// Nearest positive ray parameter of a ray from the origin along unit `d`, with the normal.
fn intersect(l: &Local, d: DVec3) -> Option<(f64, DVec3)> {
    const EPS: f64 = 1e-9;
    match *l {
        Local::Sphere { c, r } => sphere(DVec3::ZERO, d, c, r).map(|t| (t, (d * t - c) / r)),
        Local::Capsule { a, b, r } => {
            // Inigo Quilez's capsule intersection.
            let ba = b - a;
            let oa = -a;
            let baba = ba.dot(ba);
            let bard = ba.dot(d);
            let baoa = ba.dot(oa);
            let rdoa = d.dot(oa);
            let oaoa = oa.dot(oa);
            let qa = baba - bard * bard;
            let qb = baba * rdoa - baoa * bard;
            let qc = baba * oaoa - baoa * baoa - r * r * baba;
            let h = qb * qb - qa * qc;
            if h >= 0.0 && qa > EPS {
                let t = (-qb - h.sqrt()) / qa;
                let y = baoa + t * bard;
                if y > 0.0 && y < baba && t > EPS {
                    let p = d * t;
                    let s = (p - a).dot(ba) / baba;
                    return Some((t, (p - (a + ba * s)) / r));
                }
            }
            // The caps.
            let ta = sphere(DVec3::ZERO, d, a, r);
            let tb = sphere(DVec3::ZERO, d, b, r);
            match (ta, tb) {
                (Some(x), Some(y)) if y < x => Some((y, (d * y - b) / r)),
                (Some(x), _) => Some((x, (d * x - a) / r)),
                (None, Some(y)) => Some((y, (d * y - b) / r)),
                _ => None,
            }
        }
        Local::Ellipsoid { c, inv } => {
            let o = inv * (-c);
            let dd = inv * d;
            let a = dd.dot(dd);
            let b = o.dot(dd);
            let cc = o.dot(o) - 1.0;
            let h = b * b - a * cc;
            if h < 0.0 {
                return None;
            }
            let t = (-b - h.sqrt()) / a;
            if t <= EPS {
                return None;
            }
            let q = o + dd * t;
            Some((t, (inv.transpose() * q).normalize()))
        }
        Local::Cylinder { a, b, r } => {
            // Inigo Quilez's capped cylinder.
            let ba = b - a;
            let oc = -a;
            let baba = ba.dot(ba);
            let bard = ba.dot(d);
            let baoc = ba.dot(oc);
            let k2 = baba - bard * bard;
            let k1 = baba * oc.dot(d) - baoc * bard;
            let k0 = baba * oc.dot(oc) - baoc * baoc - r * r * baba;
            let h = k1 * k1 - k2 * k0;
            if h < 0.0 || k2.abs() < EPS {
                // Parallel to the axis: only the caps can be hit.
                if k2.abs() < EPS && k0 < 0.0 {
                    let t = (if bard > 0.0 { -baoc } else { baba - baoc }) / bard;
                    if t > EPS {
                        return Some((t, ba.normalize() * -bard.signum()));
                    }
                }
                return None;
            }
            let hs = h.sqrt();
            let t = (-k1 - hs) / k2;
            let y = baoc + t * bard;
            if y > 0.0 && y < baba && t > EPS {
                let p = d * t;
                let axis_pt = a + ba * ((p - a).dot(ba) / baba);
                return Some((t, (p - axis_pt) / r));
            }
            let t = ((if y < 0.0 { 0.0 } else { baba }) - baoc) / bard;
            if t > EPS && (k1 + k2 * t).abs() < hs {
                return Some((t, ba.normalize() * y.signum()));
            }
            None
        }
        Local::Cuboid { c, rot_t, half } => {
            let o = rot_t * (-c);
            let dd = rot_t * d;
            let mut t_near = f64::NEG_INFINITY;
            let mut t_far = f64::INFINITY;
            let mut axis = 0;
            for k in 0..3 {
                if dd[k].abs() < 1e-15 {
                    if o[k].abs() > half[k] {
                        return None;
                    }
                    continue;
                }
                let t1 = (-half[k] - o[k]) / dd[k];
                let t2 = (half[k] - o[k]) / dd[k];
                let (lo, hi) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
                if lo > t_near {
                    t_near = lo;
                    axis = k;
                }
                t_far = t_far.min(hi);
            }
            if t_near > t_far || t_near <= EPS {
                return None;
            }
            let mut n = DVec3::ZERO;
            n[axis] = -dd[axis].signum();
            Some((t_near, rot_t.transpose() * n))
        }
    }
}

fn sphere(o: DVec3, d: DVec3, c: DVec3, r: f64) -> Option<f64> {
    let oc = o - c;
    let b = oc.dot(d);
    let cc = oc.dot(oc) - r * r;
    let h = b * b - cc;
    if h < 0.0 {
        return None;
    }
    let t = -b - h.sqrt();
    (t > 1e-9).then_some(t)
}

impl Renderer {
    pub fn new(camera: Camera) -> Self {
        let k = camera.intrinsics;
        let mut rays = Vec::with_capacity((k.width * k.height) as usize);
        for y in 0..k.height {
            for x in 0..k.width {
                rays.push(camera.ray_camera(DVec2::new(x as f64, y as f64)));
            }
        }
        Renderer { camera, rays, supersample: 1 }
    }

    /// A renderer for `trace` and `joint_visibility` only (no per-pixel rays are made, so
    /// `render` must not be called on it).
    pub fn for_tracing(camera: Camera) -> Self {
        Renderer { camera, rays: Vec::new(), supersample: 1 }
    }

    /// A renderer that integrates over the pixel area where the colour changes within a
    /// pixel's neighbourhood (`n x n` rays there), as a sensor does: edges then have the
    /// sub-pixel grey levels that corner refinement relies on. Masks, depth and primitive
    /// ids stay those of the pixel-centre ray.
    pub fn with_supersampling(camera: Camera, n: u32) -> Self {
        let mut r = Renderer::new(camera);
        r.supersample = n.max(1);
        r
    }

    pub fn width(&self) -> u32 {
        self.camera.intrinsics.width
    }
    pub fn height(&self) -> u32 {
        self.camera.intrinsics.height
    }

    fn locals(&self, scene: &Scene) -> Vec<(Local, [u32; 4])> {
        let rot = self.camera.rotation();
        let t = self.camera.translation_mm();
        let (w, h) = (self.width(), self.height());
        scene
            .primitives
            .iter()
            .map(|p| {
                let (local, c, r) = to_local(&p.shape, rot, t);
                (local, self.screen_box(c, r, w, h))
            })
            .collect()
    }

    /// Re-renders the pixels on a colour edge (a jump to a neighbour, or another primitive) as
    /// the mean of `supersample`² rays over the pixel's area. Kept out of `render` so that the
    /// main tracing loop stays small enough for the compiler to inline the intersections.
    #[inline(never)]
    fn supersample_edges(
        &self,
        scene: &Scene,
        locals: &[(Local, [u32; 4])],
        skin: Option<&SkinUnion>,
        id_buf: &[u32],
        rgb: &image::RgbImage,
        shade: &dyn Fn(usize, DVec3, f64, DVec3) -> [f32; 3],
    ) -> Vec<(usize, [f32; 3])> {
        let (w, h) = (self.width(), self.height());
        let n = (w * h) as usize;
        let px = rgb.as_raw();
        let ss = self.supersample;
        // Mark both pixels of every differing right or down neighbour pair.
        let (wi, hi) = (w as usize, h as usize);
        let mut mark = vec![false; n];
        let differ = |a: usize, b: usize| {
            id_buf[a] != id_buf[b]
                || px[3 * a].abs_diff(px[3 * b]) > 20
                || px[3 * a + 1].abs_diff(px[3 * b + 1]) > 20
                || px[3 * a + 2].abs_diff(px[3 * b + 2]) > 20
        };
        for y in 0..hi {
            let row = y * wi;
            for x in 0..wi {
                let k = row + x;
                if x + 1 < wi && differ(k, k + 1) {
                    mark[k] = true;
                    mark[k + 1] = true;
                }
                if y + 1 < hi && differ(k, k + wi) {
                    mark[k] = true;
                    mark[k + wi] = true;
                }
            }
        }
        let edges: Vec<usize> = (0..n).filter(|&k| mark[k]).collect();
        let mut out = Vec::with_capacity(edges.len());
        for k in edges {
            let (x, y) = (k % wi, k / wi);
            // A ray inside the pixel's area can only meet what the rays at the pixel and its
            // neighbours' centres met (or nothing): test just those primitives.
            let (mut candidates, mut count) = ([u32::MAX; 9], 0usize);
            for ny in y.saturating_sub(1)..(y + 2).min(hi) {
                for nx in x.saturating_sub(1)..(x + 2).min(wi) {
                    let id = id_buf[ny * wi + nx];
                    if id != u32::MAX && !candidates[..count].contains(&id) {
                        candidates[count] = id;
                        count += 1;
                    }
                }
            }
            // Sub-pixel rays interpolated from the pixel-centre ray table (the lens is
            // smooth at this scale), towards the neighbour on each side.
            let ray_at = |dx: f64, dy: f64| -> DVec3 {
                let xs = if dx < 0.0 { x.saturating_sub(1) } else { (x + 1).min(wi - 1) };
                let ys = if dy < 0.0 { y.saturating_sub(1) } else { (y + 1).min(hi - 1) };
                let (ax, ay) = (dx.abs(), dy.abs());
                let r00 = self.rays[k];
                let r10 = self.rays[y * wi + xs];
                let r01 = self.rays[ys * wi + x];
                let r11 = self.rays[ys * wi + xs];
                let r = r00 * (1.0 - ax) * (1.0 - ay) + r10 * ax * (1.0 - ay) + r01 * (1.0 - ax) * ay + r11 * ax * ay;
                r * (r00.length() / r.length())
            };
            let mut acc = [0.0f32; 3];
            let mut backdrop = None;
            for sy in 0..ss {
                for sx in 0..ss {
                    let dx = (sx as f64 + 0.5) / ss as f64 - 0.5;
                    let dy = (sy as f64 + 0.5) / ss as f64 - 0.5;
                    let ray = ray_at(dx, dy);
                    let mut best: Option<(f64, usize, DVec3)> = None;
                    let mut near_skin = false;
                    for &i in &candidates[..count] {
                        // The skin's surface is its smooth union, not its primitives.
                        if skin.is_some_and(|s| s.is_part[i as usize]) {
                            near_skin = true;
                            continue;
                        }
                        if let Some((t, nrm)) = intersect(&locals[i as usize].0, ray)
                            && best.is_none_or(|(bt, _, _)| t < bt)
                        {
                            best = Some((t, i as usize, nrm));
                        }
                    }
                    if let Some(s) = skin.filter(|_| near_skin)
                        && let Some(hit) = s.hit(ray, best.map_or(f64::INFINITY, |b| b.0))
                    {
                        best = Some(hit);
                    }
                    let c = match best {
                        Some((t, i, nrm)) => shade(i, ray, t, nrm),
                        None => {
                            *backdrop.get_or_insert_with(|| background(&scene.background, x as u32, y as u32, w, h))
                        }
                    };
                    for ch in 0..3 {
                        acc[ch] += c[ch] / (ss * ss) as f32;
                    }
                }
            }
            out.push((k, acc));
        }
        out
    }

    /// Replaces the skin's primitives in the z-buffer by their smooth union: every pixel whose
    /// ray passes near the skin is traced again against `skin`'s field, and keeps whichever of
    /// that surface and the nearest other primitive comes first.
    #[inline(never)]
    fn smooth_skin_pass(&self, skin: &SkinUnion, t_buf: &mut [f64], id_buf: &mut [u32], normals: &mut [DVec3]) {
        let (w, h) = (self.width(), self.height());
        let n = (w * h) as usize;
        // Which parts each pixel's ray comes within reach of, gathered part by part over its
        // screen box (most are small), then grouped by pixel.
        let mut reached: Vec<(u32, u16, f32, f32)> = Vec::new();
        let mut count = vec![0u32; n + 1];
        for (i, part) in skin.parts.iter().enumerate() {
            let bx = self.screen_box(part.centre, part.bound, w, h);
            for y in bx[1]..bx[3] {
                for x in bx[0]..bx[2] {
                    let k = (y * w + x) as usize;
                    if let Some((t_in, t_far)) = part.reach(self.rays[k]) {
                        reached.push((k as u32, i as u16, t_in as f32, t_far as f32));
                        count[k + 1] += 1;
                    }
                }
            }
        }
        for k in 0..n {
            count[k + 1] += count[k];
        }
        let mut fill = count.clone();
        let mut slots = vec![(0u16, 0.0f32, 0.0f32); reached.len()];
        for &(k, i, t_in, t_far) in &reached {
            slots[fill[k as usize] as usize] = (i, t_in, t_far);
            fill[k as usize] += 1;
        }
        let mut near = [0u16; 64];
        for k in 0..n {
            let these = &slots[count[k] as usize..count[k + 1] as usize];
            // With one part or none in reach the z-buffer's answer is already the surface.
            if these.len() < 2 {
                continue;
            }
            let (mut t0, mut t1) = (f64::INFINITY, 0.0f64);
            let m = these.len().min(near.len());
            for (slot, &(i, t_in, t_far)) in near.iter_mut().zip(these) {
                *slot = i;
                t0 = t0.min(f64::from(t_in));
                t1 = t1.max(f64::from(t_far));
            }
            // The union's own hit bounds the smooth one (which encloses it) from behind.
            let behind =
                if id_buf[k] != u32::MAX && skin.is_part[id_buf[k] as usize] { t_buf[k] + 1e-6 } else { t_buf[k] };
            if let Some((t, prim, nrm)) = skin.march(self.rays[k], &near[..m], t0, t1, behind) {
                t_buf[k] = t;
                id_buf[k] = prim as u32;
                normals[k] = nrm;
            }
        }
    }

    /// Pixel box `[x0, y0, x1, y1)` that a camera-frame bounding sphere can cover.
    fn screen_box(&self, c: DVec3, r: f64, w: u32, h: u32) -> [u32; 4] {
        if c.z - r <= 1.0 {
            return if c.z + r <= 0.0 { [0, 0, 0, 0] } else { [0, 0, w, h] };
        }
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for i in 0..8 {
            let corner = c + DVec3::new(
                if i & 1 == 0 { -r } else { r },
                if i & 2 == 0 { -r } else { r },
                if i & 4 == 0 { -r } else { r },
            );
            let Some(p) = self.camera.project_camera(corner) else { return [0, 0, w, h] };
            x0 = x0.min(p.x);
            y0 = y0.min(p.y);
            x1 = x1.max(p.x);
            y1 = y1.max(p.y);
        }
        let clamp = |v: f64, hi: u32| v.clamp(0.0, hi as f64) as u32;
        [clamp(x0 - 2.0, w), clamp(y0 - 2.0, h), clamp(x1 + 3.0, w), clamp(y1 + 3.0, h)]
    }

    /// Nearest hit along the camera-frame ray `d`: (ray parameter mm, primitive index, normal).
    pub fn trace(&self, scene: &Scene, d: DVec3) -> Option<(f64, usize, DVec3)> {
        let rot = self.camera.rotation();
        let t = self.camera.translation_mm();
        let mut best: Option<(f64, usize, DVec3)> = None;
        for (i, p) in scene.primitives.iter().enumerate() {
            let (local, _, _) = to_local(&p.shape, rot, t);
            if let Some((tt, n)) = intersect(&local, d)
                && best.is_none_or(|(bt, _, _)| tt < bt)
            {
                best = Some((tt, i, n));
            }
        }
        best
    }

    /// Renders `scene` into a new [`Render`].
    pub fn render(&self, scene: &Scene) -> Render {
        let (w, h) = (self.width(), self.height());
        let n = (w * h) as usize;
        let mut t_buf = vec![f64::INFINITY; n];
        let mut id_buf = vec![u32::MAX; n];
        let mut normals = vec![DVec3::ZERO; n];
        let locals = self.locals(scene);
        for (i, (local, bx)) in locals.iter().enumerate() {
            for y in bx[1]..bx[3] {
                let row = (y * w) as usize;
                for x in bx[0]..bx[2] {
                    let k = row + x as usize;
                    if let Some((t, nrm)) = intersect(local, self.rays[k])
                        && t < t_buf[k]
                    {
                        t_buf[k] = t;
                        id_buf[k] = i as u32;
                        normals[k] = nrm;
                    }
                }
            }
        }
        let skin = SkinUnion::of(scene, &locals);
        if let Some(skin) = &skin {
            self.smooth_skin_pass(skin, &mut t_buf, &mut id_buf, &mut normals);
        }
        let shader = Shader::new(self, scene, &locals);
        let mut out = Render {
            rgb: image::RgbImage::new(w, h),
            hand_mask: image::GrayImage::new(w, h),
            object_mask: image::GrayImage::new(w, h),
            depth_mm: vec![0.0; n],
            primitive: Vec::new(),
        };
        for k in 0..n {
            let (x, y) = ((k as u32) % w, (k as u32) / w);
            let colour = if id_buf[k] == u32::MAX {
                background(&scene.background, x, y, w, h)
            } else {
                let prim = &scene.primitives[id_buf[k] as usize];
                out.depth_mm[k] = (self.rays[k] * t_buf[k]).z as f32;
                match prim.label {
                    Label::Hand { .. } => out.hand_mask.put_pixel(x, y, image::Luma([255])),
                    Label::Object => out.object_mask.put_pixel(x, y, image::Luma([255])),
                    _ => {}
                }
                shader.shade(id_buf[k] as usize, self.rays[k], t_buf[k], normals[k], k as u64)
            };
            out.rgb.put_pixel(x, y, image::Rgb(colour.map(|c| (c.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)));
        }
        if self.supersample > 1 {
            let shade =
                |prim: usize, ray: DVec3, t: f64, normal: DVec3| -> [f32; 3] { shader.shade(prim, ray, t, normal, 0) };
            for (k, c) in self.supersample_edges(scene, &locals, skin.as_ref(), &id_buf, &out.rgb, &shade) {
                out.rgb.put_pixel(
                    (k as u32) % w,
                    (k as u32) / w,
                    image::Rgb(c.map(|c| (c.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)),
                );
            }
        }
        out.primitive = id_buf;
        out
    }
}

/// A surface's colour at a world point, before shading.
pub(crate) fn surface_albedo(surface: &Surface, p_world: DVec3) -> [f32; 3] {
    match surface {
        Surface::Solid(c) => *c,
        Surface::Checker { a, b, cell_mm } => {
            let q = (p_world / *cell_mm).floor();
            if (q.x + q.y + q.z).rem_euclid(2.0) < 1.0 { *a } else { *b }
        }
        Surface::Aruco { cube, rotation, translation_mm } => {
            let p = *rotation * p_world + *translation_mm;
            if aruco_white(cube, p) { [0.92, 0.92, 0.9] } else { [0.04, 0.04, 0.05] }
        }
        Surface::Board { board, rotation, translation_mm } => {
            let p = *rotation * p_world + *translation_mm;
            let white = p.z.abs() > 0.5 || board.white_at(glam::DVec2::new(p.x, p.y));
            if white { [0.92, 0.92, 0.9] } else { [0.04, 0.04, 0.05] }
        }
        Surface::Skin(look) => look.albedo(p_world),
        Surface::Texture { image, origin_mm, u_axis, v_axis, tile_mm, tint } => {
            let q = p_world - *origin_mm;
            let (iw, ih) = image.dimensions();
            let u = (q.dot(*u_axis) / tile_mm).rem_euclid(1.0);
            let v = (q.dot(*v_axis) / tile_mm).rem_euclid(1.0);
            let px = image.get_pixel(((u * iw as f64) as u32).min(iw - 1), ((v * ih as f64) as u32).min(ih - 1));
            std::array::from_fn(|c| tint[c] * f32::from(px[c]) / 255.0)
        }
    }
}

/// Shading of one scene from one camera: plain Lambert plus ambient, or the rich lighting
/// of `Light::rich` (everything in the camera frame).
struct Shader<'a> {
    scene: &'a Scene,
    locals: &'a [(Local, [u32; 4])],
    /// Camera-frame bounding spheres of the primitives, to skip most shadow-ray tests.
    bounds: Vec<(DVec3, f64)>,
    rot_t: DMat3,
    centre: DVec3,
    light_c: DVec3,
    fill_c: DVec3,
    up_c: DVec3,
}

impl<'a> Shader<'a> {
    fn new(renderer: &Renderer, scene: &'a Scene, locals: &'a [(Local, [u32; 4])]) -> Self {
        let rot = renderer.camera.rotation();
        let t = renderer.camera.translation_mm();
        let bounds = match &scene.light.rich {
            Some(_) => scene
                .primitives
                .iter()
                .map(|p| {
                    let (_, c, r) = to_local(&p.shape, rot, t);
                    (c, r)
                })
                .collect(),
            None => Vec::new(),
        };
        let fill = scene.light.rich.as_ref().map_or(DVec3::Z, |r| r.fill_direction);
        Shader {
            scene,
            locals,
            bounds,
            rot_t: rot.transpose(),
            centre: renderer.camera.centre_mm(),
            light_c: (rot * scene.light.direction).normalize(),
            fill_c: (rot * fill).normalize_or_zero(),
            // The egocentric world frame has y down.
            up_c: rot * DVec3::NEG_Y,
        }
    }

    /// Colour (linear 0..1) of primitive `prim` hit at `ray * t` with normal `normal`; `pixel`
    /// seeds the shadow rays' jitter.
    fn shade(&self, prim: usize, ray: DVec3, t: f64, normal: DVec3, pixel: u64) -> [f32; 3] {
        let primitive = &self.scene.primitives[prim];
        let p_cam = ray * t;
        let p_world = self.rot_t * p_cam + self.centre;
        let albedo = surface_albedo(&primitive.surface, p_world);
        let mut n = if normal.dot(ray) > 0.0 { -normal } else { normal };
        let light = &self.scene.light;
        let Some(rich) = &light.rich else {
            let lambert = (-self.light_c.dot(n)).max(0.0) as f32;
            let s = light.ambient + light.diffuse * lambert;
            return [albedo[0] * s, albedo[1] * s, albedo[2] * s];
        };
        let skin = matches!(primitive.surface, Surface::Skin(_));
        if skin && rich.blend_mm > 0.0 {
            n = self.blended_normal(p_cam, n, rich.blend_mm);
        }
        let l = -self.light_c;
        let v = -ray.normalize();
        let ndl = n.dot(l) as f32;
        let wrap = if skin { rich.skin_wrap } else { 0.0 };
        let diffuse = ((ndl + wrap) / (1.0 + wrap)).max(0.0);
        let visible = if diffuse > 0.0 && rich.shadow_strength > 0.0 {
            self.light_visibility(p_cam + n * 0.3, l, rich.shadow_softness_rad, pixel)
        } else {
            1.0
        };
        let lit = 1.0 - rich.shadow_strength * (1.0 - visible);
        let spec = if ndl > 0.0 {
            rich.specular * (n.dot((l + v).normalize()).max(0.0) as f32).powf(rich.shininess) * lit
        } else {
            0.0
        };
        let fill = (-self.fill_c.dot(n)).max(0.0) as f32;
        let hemi = 0.75 + 0.25 * n.dot(self.up_c) as f32;
        std::array::from_fn(|c| {
            albedo[c]
                * (light.ambient * rich.ambient_colour[c] * hemi
                    + light.diffuse * rich.key_colour[c] * diffuse * lit
                    + rich.fill_colour[c] * fill)
                + spec * rich.key_colour[c]
        })
    }

    /// The normal of the smooth union of the skin's primitives near `p` (exponential
    /// smooth-min of their distances): creases where capsules meet are rounded off in shading.
    fn blended_normal(&self, p: DVec3, n0: DVec3, k: f64) -> DVec3 {
        let mut acc = DVec3::ZERO;
        for (i, prim) in self.scene.primitives.iter().enumerate() {
            if !matches!(prim.surface, Surface::Skin(_)) {
                continue;
            }
            let (c, r) = self.bounds[i];
            if p.distance(c) > r + 6.0 * k {
                continue;
            }
            if let Some((d, g)) = distance_gradient(&self.locals[i].0, p)
                && d < 6.0 * k
            {
                acc += g * (-d.max(-k) / k).exp();
            }
        }
        let n = acc.normalize_or_zero();
        if n == DVec3::ZERO || n.dot(n0) < 0.0 { n0 } else { n }
    }

    /// Fraction of three jittered rays towards the key light (a disc of angular radius
    /// `softness`) that leave the scene unblocked.
    fn light_visibility(&self, o: DVec3, l: DVec3, softness: f64, pixel: u64) -> f32 {
        let e1 = l.any_orthonormal_vector();
        let e2 = l.cross(e1);
        let mut h = pixel.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        h ^= h >> 29;
        let phase = (h % 1024) as f64 / 1024.0 * std::f64::consts::TAU;
        let mut free = 0;
        for s in 0..3 {
            let a = phase + s as f64 * 2.399_963;
            let r = softness * ((s as f64 + 0.5) / 3.0).sqrt();
            let d = (l + e1 * (r * a.cos()) + e2 * (r * a.sin())).normalize();
            let blocked = self.locals.iter().zip(&self.bounds).any(|((local, _), &(c, rad))| {
                // Skip spheres the ray cannot meet.
                let oc = c - o;
                let along = oc.dot(d);
                if along < -rad || oc.length_squared() - along * along > rad * rad {
                    return false;
                }
                intersect(&shifted(local, o), d).is_some()
            });
            if !blocked {
                free += 1;
            }
        }
        free as f32 / 3.0
    }
}

/// The hand's organic surface: the smooth union of the primitives with a `Surface::Skin`
/// whose look asks for one (`SkinLook::organic_mm` > 0), the zero set of
/// `-k ln Σ exp(-d_i / k)` over their signed distances `d_i`. Fingers then grow into the palm
/// with webs between them, phalanges of different radii join without steps, and the outline
/// stops being a chain of capsules; the normal is the field's gradient. The field is at most
/// every `d_i` and 1-Lipschitz, so sphere tracing it is safe; it lies at most `k ln n` outside
/// the plain union (n primitives at one point), and primitives more than `REACH` k away
/// weigh under e^-4 and are left out.
struct SkinUnion {
    k: f64,
    parts: Vec<SkinPart>,
    /// By scene primitive: whether it is one of `parts`.
    is_part: Vec<bool>,
}

struct SkinPart {
    prim: usize,
    shape: Local,
    /// The shape grown by `REACH` k: rays that miss it miss the smooth surface near it.
    grown: Local,
    centre: DVec3,
    /// Bounding-sphere radius of `grown`.
    bound: f64,
}

impl SkinPart {
    /// Where the unit ray `d` enters the grown shape, and a ray parameter past all of it.
    fn reach(&self, d: DVec3) -> Option<(f64, f64)> {
        let along = self.centre.dot(d);
        if self.centre.length_squared() - along * along > self.bound * self.bound {
            return None;
        }
        intersect(&self.grown, d).map(|(t_in, _)| (t_in, along + self.bound))
    }
}

impl SkinUnion {
    const REACH: f64 = 4.0;
    const MAX_STEPS: usize = 96;
    /// How close (mm) to the zero set counts as a hit.
    const HIT_MM: f64 = 0.01;

    fn of(scene: &Scene, locals: &[(Local, [u32; 4])]) -> Option<SkinUnion> {
        let k = scene
            .primitives
            .iter()
            .filter_map(|p| match &p.surface {
                Surface::Skin(look) => Some(look.organic_mm),
                _ => None,
            })
            .fold(0.0, f64::max);
        if k <= 0.0 {
            return None;
        }
        let mut parts = Vec::new();
        let mut is_part = vec![false; scene.primitives.len()];
        for (i, p) in scene.primitives.iter().enumerate() {
            if !matches!(p.surface, Surface::Skin(_)) {
                continue;
            }
            let by = Self::REACH * k;
            let (grown, centre, bound) = match locals[i].0 {
                Local::Sphere { c, r } => (Local::Sphere { c, r: r + by }, c, r + by),
                Local::Capsule { a, b, r } => {
                    (Local::Capsule { a, b, r: r + by }, 0.5 * (a + b), 0.5 * a.distance(b) + r + by)
                }
                Local::Ellipsoid { c, inv } => {
                    // The shape grown by `by` lies inside the ellipsoid with each semi-axis
                    // `by` longer.
                    let axes = inv.inverse();
                    let grow = |v: DVec3| v * ((v.length() + by) / v.length().max(1e-9));
                    let grown = DMat3::from_cols(grow(axes.x_axis), grow(axes.y_axis), grow(axes.z_axis));
                    let bound = grown.x_axis.length().max(grown.y_axis.length()).max(grown.z_axis.length());
                    (Local::Ellipsoid { c, inv: grown.inverse() }, c, bound)
                }
                // No distance for these: they stay plain primitives.
                Local::Cylinder { .. } | Local::Cuboid { .. } => continue,
            };
            is_part[i] = true;
            parts.push(SkinPart { prim: i, shape: locals[i].0.clone(), grown, centre, bound });
        }
        (!parts.is_empty()).then_some(SkinUnion { k, parts, is_part })
    }

    /// The field at `p` over `near` (indices into `parts`), and with `grad` the nearest
    /// primitive and the field's unit gradient.
    fn field(&self, p: DVec3, near: &[u16], grad: bool) -> (f64, usize, DVec3) {
        let mut d_min = f64::INFINITY;
        let mut nearest = 0usize;
        let mut ds = [0.0f64; 64];
        let mut gs = [DVec3::ZERO; 64];
        for (j, &i) in near.iter().enumerate() {
            let (d, g) = distance_gradient(&self.parts[i as usize].shape, p).unwrap_or((f64::INFINITY, DVec3::ZERO));
            ds[j] = d;
            gs[j] = g;
            if d < d_min {
                d_min = d;
                nearest = self.parts[i as usize].prim;
            }
        }
        let mut sum = 0.0;
        let mut g_sum = DVec3::ZERO;
        for j in 0..near.len() {
            if ds[j] - d_min > Self::REACH * self.k {
                continue;
            }
            let wgt = (-(ds[j] - d_min) / self.k).exp();
            sum += wgt;
            if grad {
                g_sum += gs[j] * wgt;
            }
        }
        (d_min - self.k * sum.max(1.0).ln(), nearest, g_sum.normalize_or_zero())
    }

    /// The first point of the smooth surface along the unit camera-frame ray `d` before
    /// `t_limit`: (ray parameter, nearest primitive, normal).
    fn hit(&self, d: DVec3, t_limit: f64) -> Option<(f64, usize, DVec3)> {
        let mut near = [0u16; 64];
        let mut count = 0;
        let (mut t0, mut t1) = (f64::INFINITY, 0.0f64);
        for (i, part) in self.parts.iter().enumerate() {
            if count == near.len() {
                break;
            }
            if let Some((t_in, t_far)) = part.reach(d) {
                near[count] = i as u16;
                count += 1;
                t0 = t0.min(t_in);
                t1 = t1.max(t_far);
            }
        }
        self.march(d, &near[..count], t0, t1, t_limit)
    }

    /// `hit` for a ray whose parts within reach are `near` (indices into `parts`), entered
    /// first at `t0` and all behind at `t1`.
    fn march(&self, d: DVec3, near: &[u16], t0: f64, t1: f64, t_limit: f64) -> Option<(f64, usize, DVec3)> {
        match near {
            [] => return None,
            [only] => {
                // One primitive within reach: the field is its own distance, the surface itself.
                let part = &self.parts[*only as usize];
                return intersect(&part.shape, d).filter(|(t, _)| *t <= t_limit).map(|(t, n)| (t, part.prim, n));
            }
            _ => {}
        }
        let t_end = t1.min(t_limit);
        let mut t = t0.max(0.0);
        let mut before = t;
        for _ in 0..Self::MAX_STEPS {
            if t > t_end {
                return None;
            }
            let (f, _, _) = self.field(d * t, near, false);
            if f < Self::HIT_MM {
                if f < -Self::HIT_MM {
                    // Stepped in (the ellipsoid's distance is first-order): bisect back out.
                    let (mut lo, mut hi) = (before, t);
                    for _ in 0..12 {
                        let mid = 0.5 * (lo + hi);
                        if self.field(d * mid, near, false).0 > 0.0 { lo = mid } else { hi = mid }
                    }
                    t = hi;
                }
                if t > t_limit {
                    return None;
                }
                let (_, prim, n) = self.field(d * t, near, true);
                return Some((t, prim, if n == DVec3::ZERO { -d } else { n }));
            }
            before = t;
            t += f;
        }
        None
    }
}

/// `l` moved so that `o` is the origin (rays from `o`).
fn shifted(l: &Local, o: DVec3) -> Local {
    match *l {
        Local::Sphere { c, r } => Local::Sphere { c: c - o, r },
        Local::Capsule { a, b, r } => Local::Capsule { a: a - o, b: b - o, r },
        Local::Ellipsoid { c, inv } => Local::Ellipsoid { c: c - o, inv },
        Local::Cylinder { a, b, r } => Local::Cylinder { a: a - o, b: b - o, r },
        Local::Cuboid { c, rot_t, half } => Local::Cuboid { c: c - o, rot_t, half },
    }
}

/// Signed distance (mm, approximate for ellipsoids) from `p` to the shape, and its gradient.
fn distance_gradient(l: &Local, p: DVec3) -> Option<(f64, DVec3)> {
    match *l {
        Local::Sphere { c, r } => {
            let q = p - c;
            let len = q.length();
            (len > 1e-9).then(|| (len - r, q / len))
        }
        Local::Capsule { a, b, r } => {
            let ba = b - a;
            let s = ((p - a).dot(ba) / ba.length_squared().max(1e-12)).clamp(0.0, 1.0);
            let q = p - (a + ba * s);
            let len = q.length();
            (len > 1e-9).then(|| (len - r, q / len))
        }
        Local::Ellipsoid { c, inv } => {
            let q = inv * (p - c);
            let len = q.length();
            let g = (inv.transpose() * q).normalize_or_zero();
            // First-order distance: (|q| - 1) over the gradient of |q| along the normal.
            let grad_len = (inv.transpose() * (q / len.max(1e-9))).length().max(1e-9);
            (len > 1e-9).then(|| ((len - 1.0) / grad_len, g))
        }
        Local::Cylinder { .. } | Local::Cuboid { .. } => None,
    }
}

/// Whether the cube is white at cube-frame point `p` (on its surface).
pub fn aruco_white(cube: &ArucoCube, p: DVec3) -> bool {
    let dict = cube.dictionary.dictionary();
    let cells = (dict.size + 2) as f64;
    for m in &cube.markers {
        let n = DVec3::from_array(m.face.normal());
        let on_face = if n.max_element() > 0.0 { cube.edge_mm } else { 0.0 };
        let k = if n.x != 0.0 {
            0
        } else if n.y != 0.0 {
            1
        } else {
            2
        };
        if (p[k] - on_face).abs() > 0.05 * cube.edge_mm {
            continue;
        }
        let tl = DVec3::from_array(m.corners_mm[0]);
        let u = (DVec3::from_array(m.corners_mm[1]) - tl) / cube.marker_mm;
        let v = (DVec3::from_array(m.corners_mm[3]) - tl) / cube.marker_mm;
        let a = (p - tl).dot(u) / cube.marker_mm;
        let b = (p - tl).dot(v) / cube.marker_mm;
        if (0.0..1.0).contains(&a) && (0.0..1.0).contains(&b) {
            return dict.cell_white(m.id, (b * cells) as usize, (a * cells) as usize);
        }
    }
    true
}

fn background(bg: &Background, x: u32, y: u32, w: u32, h: u32) -> [f32; 3] {
    match bg {
        Background::Colour(c) => *c,
        Background::Procedural { seed, base } => {
            // A few smooth waves with seeded phases: cheap, deterministic clutter.
            let s = *seed as f64;
            let (fx, fy) = (x as f64 / w.max(1) as f64, y as f64 / h.max(1) as f64);
            let v1 = (fx * 7.3 + s.sin() * 3.0).sin() * (fy * 5.1 + s.cos() * 2.0).cos();
            let v2 = ((fx + fy) * 13.7 + s * 0.37).sin();
            let g = (0.5 + 0.25 * v1 + 0.15 * v2) as f32;
            [base[0] * (0.5 + g), base[1] * (0.6 + 0.8 * g), base[2] * (1.2 - 0.6 * g)]
        }
        Background::Image(img) => {
            let (iw, ih) = img.dimensions();
            let px = img.get_pixel(
                ((x as u64 * iw as u64) / w.max(1) as u64).min(iw as u64 - 1) as u32,
                ((y as u64 * ih as u64) / h.max(1) as u64).min(ih as u64 - 1) as u32,
            );
            [px[0] as f32 / 255.0, px[1] as f32 / 255.0, px[2] as f32 / 255.0]
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;

    fn scene(prims: Vec<Primitive>) -> Scene {
        Scene {
            primitives: prims,
            light: Light { direction: DVec3::new(0.0, 0.0, 1.0), ambient: 0.3, diffuse: 0.7, rich: None },
            background: Background::Colour([0.0, 1.0, 0.0]),
        }
    }

    fn cam() -> Camera {
        Camera::look_at(Intrinsics::from_fov(64, 48, 1.0), DVec3::ZERO, DVec3::Z, DVec3::NEG_Y)
    }

    #[test]
    fn every_shape_renders_at_its_depth() {
        let r = Renderer::new(cam());
        let shapes = [
            Shape::Sphere { centre: DVec3::new(0.0, 0.0, 300.0), radius: 20.0 },
            Shape::Capsule { a: DVec3::new(-30.0, 0.0, 300.0), b: DVec3::new(30.0, 0.0, 300.0), radius: 20.0 },
            Shape::Ellipsoid {
                centre: DVec3::new(0.0, 0.0, 300.0),
                axes: DMat3::from_diagonal(DVec3::new(40.0, 30.0, 20.0)),
            },
            Shape::Cylinder { a: DVec3::new(0.0, 0.0, 280.0), b: DVec3::new(0.0, 0.0, 320.0), radius: 30.0 },
            Shape::Cuboid {
                centre: DVec3::new(0.0, 0.0, 300.0),
                rotation: DMat3::IDENTITY,
                half_mm: DVec3::splat(20.0),
            },
        ];
        for shape in shapes {
            let s = scene(vec![Primitive {
                shape: shape.clone(),
                surface: Surface::Solid([1.0; 3]),
                label: Label::Object,
            }]);
            let out = r.render(&s);
            // The centre pixels (31..33, 23..25) see the nearest surface 280 mm away.
            let k = (24 * 64 + 32) as usize;
            assert!((out.depth_mm[k] - 280.0).abs() < 0.5, "{shape:?}: depth {}", out.depth_mm[k]);
            assert_eq!(out.object_mask.get_pixel(32, 24)[0], 255);
            // Facing the light: fully lit.
            assert!(out.rgb.get_pixel(32, 24)[0] > 240, "{shape:?}");
            // A corner pixel sees the green background.
            assert_eq!(out.rgb.get_pixel(0, 0).0, [0, 255, 0]);
            assert_eq!(out.depth_mm[0], 0.0);
        }
    }

    fn skin(organic_mm: f64) -> Surface {
        let plain = crate::synth::look::SkinLook::plain([0.8, 0.6, 0.5]);
        Surface::Skin(Arc::new(crate::synth::look::SkinLook { organic_mm, ..plain }))
    }

    #[test]
    fn organic_skin_grows_a_web_where_primitives_meet_and_nowhere_else() {
        // Two fingers in a V that meet at the bottom, seen from the front, 1 px = 0.78 mm.
        let camera = Camera::look_at(Intrinsics::from_fov(128, 128, 0.4), DVec3::ZERO, DVec3::Z, DVec3::NEG_Y);
        let r = Renderer::new(camera);
        let v = |organic_mm: f64| {
            let finger = |x: f64| Primitive {
                shape: Shape::Capsule { a: DVec3::new(0.0, 15.0, 250.0), b: DVec3::new(x, -30.0, 250.0), radius: 6.0 },
                surface: skin(organic_mm),
                label: Label::Hand { joints: [1, 2, 255] },
            };
            let mut s = scene(vec![finger(-25.0), finger(25.0)]);
            s.background = Background::Colour([0.0, 0.0, 1.0]);
            r.render(&s)
        };
        let (plain, organic) = (v(0.0), v(3.0));
        let hand = |out: &Render| (0..128 * 128).filter(|&k| out.hand_mask.as_raw()[k] == 255).count();
        let row_width = |out: &Render, y: u32| (0..128).filter(|&x| out.hand_mask.get_pixel(x, y)[0] == 255).count();
        let px = |mm: f64| (mm * 64.0 / (250.0 * 0.2f64.tan()) + 63.5).round() as u32;
        // On the centre line 14 mm above the junction the capsules are 0.8 mm away: background
        // between plain capsules, inside the web (which reaches 3 ln 2 = 2.1 mm out there).
        let crotch = px(15.0 - 14.0);
        assert_eq!(plain.hand_mask.get_pixel(64, crotch)[0], 0);
        assert_eq!(organic.hand_mask.get_pixel(64, crotch)[0], 255);
        // Far from the junction each finger keeps its width (one primitive: no growth)...
        let far = px(-22.0);
        let (w0, w1) = (row_width(&plain, far), row_width(&organic, far));
        assert!(w0 > 10 && w1.abs_diff(w0) <= 1, "widths {w0} vs {w1}");
        // ...and its depth: the centre line of the left finger at that row.
        let x = (0..64).find(|&x| plain.hand_mask.get_pixel(x, far)[0] == 255).unwrap() + (w0 / 4) as u32;
        let k = (far * 128 + x) as usize;
        assert!(
            (plain.depth_mm[k] - organic.depth_mm[k]).abs() < 0.05,
            "{} vs {}",
            plain.depth_mm[k],
            organic.depth_mm[k]
        );
        // The web adds a few percent of area, not a blob.
        let (a0, a1) = (hand(&plain), hand(&organic));
        assert!(a1 > a0 + 10 && (a1 as f64) < 1.1 * a0 as f64, "area {a0} -> {a1}");
        // Plain skin renders exactly as before the organic surface existed.
        let mut s = scene(vec![Primitive {
            shape: Shape::Capsule { a: DVec3::new(0.0, 15.0, 250.0), b: DVec3::new(-25.0, -30.0, 250.0), radius: 6.0 },
            surface: Surface::Solid([0.8, 0.6, 0.5]),
            label: Label::Hand { joints: [1, 2, 255] },
        }]);
        s.background = Background::Colour([0.0, 0.0, 1.0]);
        let solid = r.render(&s);
        s.primitives[0].surface = skin(0.0);
        assert_eq!(solid.depth_mm, r.render(&s).depth_mm);
    }

    #[test]
    fn nearer_primitive_wins_and_masks_follow_labels() {
        let r = Renderer::new(cam());
        let s = scene(vec![
            Primitive {
                shape: Shape::Sphere { centre: DVec3::new(0.0, 0.0, 400.0), radius: 60.0 },
                surface: Surface::Solid([1.0, 0.0, 0.0]),
                label: Label::Hand { joints: [0, 255, 255] },
            },
            Primitive {
                shape: Shape::Sphere { centre: DVec3::new(0.0, 0.0, 250.0), radius: 10.0 },
                surface: Surface::Solid([0.0, 0.0, 1.0]),
                label: Label::Object,
            },
        ]);
        let out = r.render(&s);
        assert_eq!(out.object_mask.get_pixel(32, 24)[0], 255);
        assert_eq!(out.hand_mask.get_pixel(32, 24)[0], 0);
        assert!(out.rgb.get_pixel(32, 24)[2] > 200);
        // Beside the small sphere, the big one shows.
        assert_eq!(out.hand_mask.get_pixel(32 + 5, 24)[0], 255);
        let hit = r.trace(&s, DVec3::Z).unwrap();
        assert_eq!(hit.1, 1);
        assert!((hit.0 - 240.0).abs() < 1e-9);
    }
}
