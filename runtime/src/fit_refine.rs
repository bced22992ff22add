//! Shape refinement on the image error (thesis §3.3, §4.2.4): after the landmark fit and
//! the photometric fit, the shape and expression coefficients (and optionally the pose)
//! are refined by Levenberg–Marquardt on
//!
//! `E = image_weight · mean_s ‖I(π(p_s)) − a_s‖² / σ_I² + Σ_l w_l ‖x_l − π(p_l)‖² + Σ_i reg_i θ_i²`
//!
//! in px² like [`crate::fit`]: `p_s` are surface points (triangle + barycentrics) picked
//! from the z-buffer of the current fit, `a_s` their predicted colour (fitted albedo times
//! fitted light, held fixed within one render), `I` the photo (blurred, read bilinearly),
//! `σ_I` the photometric fit's RMS error. Points move linearly with the coefficients, so
//! the Jacobian is analytic: image gradient · projection Jacobian · basis. Each outer
//! iteration renders (visibility, normals, colours) at a reduced resolution.

use crate::blur::gaussian_blur_at;
use crate::error::AgeError;
use crate::extract::bounding_sides;
use crate::fit::{landmark_weights, pixel_scale, FitOptions, LandmarkFit, Pose, LANDMARK_COUNT};
use crate::fit_photo::{lattice_pixels, sampled_pixels, sampled_triangles, PhotoFit};
use crate::model_space::{fitted_positions, instance};
use crate::pixel_window::PixelWindow;
use crate::prt::{local_transfer, transfer_with_expression, Transfer};
use crate::render::{rasterize, vertex_normals, Raster};
use faceage_formats::image::{BilinearTaps, LinearImage};
use faceage_formats::model::{LinearModel, Model, TextureModel};
use nalgebra::{DMatrix, DVector, Matrix2x3, Rotation3, Vector3};

/// Tuning of [`refine_shape`].
#[derive(Clone, Debug, PartialEq)]
pub struct RefineOptions {
    /// Run the refinement at all (callers check [`RefineOptions::applies_to`];
    /// [`refine_shape`] ignores it). Default true, but only for models with a texture
    /// model: with the FG-NET photo model (`fit-eval`, 20 self-shadowed renders) it lowers
    /// the shape error 3.45 → 2.59 mm, and on 20 FG-NET photos the image RMS 0.0609 →
    /// 0.0587 and the landmark RMS 5.51 → 5.35 px. Without one (albedo 1) the
    /// image term is dominated by the albedo the model cannot explain: on the ICT import's
    /// renders it doubled the shape error (2.3 → 4.5 mm).
    pub enabled: bool,
    /// Also refine models without a texture model (see `enabled`). Default false.
    pub without_texture: bool,
    /// Renders (visibility and colours); each is followed by `steps` LM steps. Default 1:
    /// with more, the fit hopped between re-renders (a new render's colours changed the
    /// error its steps had lowered), and where it stopped moved with noise-level landmark
    /// changes. More renders did not lower the shape error of the `fit-eval` renders
    /// (2 renders of 6 steps: 2.60 mm, as one).
    pub iterations: usize,
    /// LM steps per render. Default 6 (converged: 10 give the same fit on the test render).
    pub steps: usize,
    /// σ (pixels of the tuned scale) of the Gaussian blur of the photo it is compared with:
    /// the steps reach the minimum from further away. Default 0.7. On the test render
    /// (landmarks 6 % too wide) the shape error falls 2.45 → 1.09 mm (unblurred → 2.60,
    /// no better than the landmark fit; 1.5 px → 0.91); on 20 renders of the FG-NET photo
    /// model (`fit-eval`, MoMo-PRT) 3.45 → 2.60 mm (unblurred 2.61, 1.5 px 2.76).
    pub photo_blur_px: f32,
    /// Surface points sampled per render (about: a lattice of the sampled region's pixels,
    /// see `fit_photo::lattice_pixels`). Default 4000.
    pub max_samples: usize,
    /// Weight of the mean normalised image error against the landmark px² (pixels of the
    /// tuned scale, [`crate::fit::pixel_scale`]): at the photometric fit's error level the
    /// image counts as much as this many px². Default 1000.
    pub image_weight: f32,
    /// Also refine rotation and translation. Default true.
    pub refine_pose: bool,
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            enabled: true,
            without_texture: false,
            iterations: 1,
            steps: 6,
            photo_blur_px: 0.7,
            max_samples: 4000,
            image_weight: 1000.0,
            refine_pose: true,
        }
    }
}

impl RefineOptions {
    /// Whether callers should refine fits of `model` (see `enabled`).
    pub fn applies_to(&self, model: &Model) -> bool {
        self.enabled && (self.without_texture || model.texture.is_some())
    }
}

/// The result of [`refine_shape`].
#[derive(Clone, Debug, PartialEq)]
pub struct Refinement {
    /// The refined fit (focal length unchanged).
    pub fit: LandmarkFit,
    /// RMS RGB error of the sampled points at the start and the end (reduced photo).
    pub image_rms_before: f32,
    pub image_rms_after: f32,
    /// Surface points of the last render.
    pub samples: usize,
}

/// A surface point: `p(θ) = p0 + B θ` (θ = shape then expression coefficients).
struct Point {
    p0: Vector3<f64>,
    basis: DMatrix<f64>,
}

/// Rows `o..o+3` of `mean + σ-scaled components` for the first `k` components.
fn vertex_basis(m: &LinearModel, k: usize, v: usize, out: &mut DMatrix<f64>, col0: usize, weight: f64) {
    let dim = m.dim as usize;
    for i in 0..k {
        for a in 0..3 {
            out[(a, col0 + i)] += weight * m.components[i * dim + 3 * v + a] as f64 * m.std_dev[i] as f64;
        }
    }
}

struct Basis<'a> {
    model: &'a Model,
    k_shape: usize,
    k_expr: usize,
}

impl Basis<'_> {
    fn point(&self, corners: &[(usize, f64)], positions: &[[f32; 3]], theta: &DVector<f64>) -> Point {
        let k = self.k_shape + self.k_expr;
        let mut basis = DMatrix::zeros(3, k);
        let mut p = Vector3::zeros();
        for &(v, w) in corners {
            let x = positions[v];
            p += Vector3::new(x[0] as f64, x[1] as f64, x[2] as f64) * w;
            vertex_basis(&self.model.shape, self.k_shape, v, &mut basis, 0, w);
            if let Some(e) = &self.model.expression {
                vertex_basis(e, self.k_expr, v, &mut basis, self.k_shape, w);
            }
        }
        // Positions are at θ: p0 = p − B θ.
        let p0 = p - &basis * theta;
        Point { p0, basis }
    }
}

/// The photometric fit's albedo texture, read bilinearly, so that a point's predicted
/// colour follows the surface point its pixel shows rather than jumping texel to texel.
struct FittedAlbedo {
    image: LinearImage,
    coverage: Vec<u8>,
}

impl FittedAlbedo {
    fn new(texture: &TextureModel, coefficients: &[f32]) -> Result<Self, AgeError> {
        let texels = texture.width as usize * texture.height as usize;
        let values = instance(&texture.linear, coefficients);
        if texels == 0 || values.len() != 3 * texels || texture.coverage.len() != texels {
            return Err(AgeError::Invalid(format!(
                "the texture model ({}×{}) has dimension {} and coverage {}",
                texture.width,
                texture.height,
                values.len(),
                texture.coverage.len()
            )));
        }
        let pixels = values.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let image = LinearImage { width: texture.width, height: texture.height, pixels };
        Ok(Self { image, coverage: texture.coverage.clone() })
    }

    /// The albedo at texture coordinate `uv`; None unless all four texels read are covered.
    fn at(&self, uv: [f32; 2]) -> Option<[f32; 3]> {
        let (w, h) = (self.image.width, self.image.height);
        let (x, y) = (uv[0] * w as f32, uv[1] * h as f32);
        let taps = BilinearTaps::new(w, h, x, y);
        let covered = |tx: u32, ty: u32| self.coverage[(ty * w + tx) as usize] != 0;
        let all = covered(taps.x0, taps.y0) && covered(taps.x1, taps.y0) && covered(taps.x0, taps.y1);
        (all && covered(taps.x1, taps.y1)).then(|| self.image.sample_bilinear(x, y))
    }
}

/// The reduced photo and its gradient, both read bilinearly.
struct ComparedPhoto {
    image: LinearImage,
    /// ∂/∂x and ∂/∂y per pixel (central differences, one-sided at the border).
    gradient: Vec<[[f32; 3]; 2]>,
}

impl ComparedPhoto {
    fn new(image: LinearImage) -> Self {
        let (w, h) = (image.width as usize, image.height as usize);
        let at = |x: usize, y: usize| image.pixels[y * w + x];
        let difference = |a: [f32; 3], b: [f32; 3], span: usize| std::array::from_fn(|c| (b[c] - a[c]) / span as f32);
        let gradient = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let (x0, x1, y0, y1) =
                    (x.saturating_sub(1), (x + 1).min(w - 1), y.saturating_sub(1), (y + 1).min(h - 1));
                [difference(at(x0, y), at(x1, y), (x1 - x0).max(1)), difference(at(x, y0), at(x, y1), (y1 - y0).max(1))]
            })
            .collect();
        Self { image, gradient }
    }

    /// Colour and gradient (∂/∂x, ∂/∂y per channel) at continuous pixel position `u`
    /// (pixel i covers [i, i+1)); None outside. The gradient is interpolated like the
    /// colour, not the slope of the bilinear colour: that slope jumps at every pixel
    /// centre, where the samples sit, and a nudge of a thousandth of a pixel then changed
    /// the first step.
    fn sample(&self, u: [f64; 2]) -> Option<([f64; 3], [[f64; 2]; 3])> {
        let (x, y) = (u[0] - 0.5, u[1] - 0.5);
        let (w, h) = (self.image.width as i64, self.image.height as i64);
        let (x0, y0) = (x.floor() as i64, y.floor() as i64);
        if x0 < 0 || y0 < 0 || x0 + 1 >= w || y0 + 1 >= h {
            return None;
        }
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let corners = [
            (x0, y0, (1.0 - fx) * (1.0 - fy)),
            (x0 + 1, y0, fx * (1.0 - fy)),
            (x0, y0 + 1, (1.0 - fx) * fy),
            (x0 + 1, y0 + 1, fx * fy),
        ];
        let mut value = [0.0; 3];
        let mut grad = [[0.0; 2]; 3];
        for (cx, cy, weight) in corners {
            let i = (cy * w + cx) as usize;
            let (v, g) = (self.image.pixels[i], self.gradient[i]);
            for ch in 0..3 {
                value[ch] += weight * v[ch] as f64;
                grad[ch][0] += weight * g[0][ch] as f64;
                grad[ch][1] += weight * g[1][ch] as f64;
            }
        }
        Some((value, grad))
    }
}

impl Pose {
    fn apply(&self, delta: &DVector<f64>) -> Pose {
        let rot = Rotation3::from_scaled_axis(Vector3::new(delta[0], delta[1], delta[2]));
        Pose {
            rotation: self.rotation * rot.matrix(),
            translation: self.translation + Vector3::new(delta[3], delta[4], delta[5]),
            ..*self
        }
    }

    /// Pixel and ∂pixel/∂q (q the camera point), or None behind the camera.
    fn project(&self, p: &Vector3<f64>) -> Option<([f64; 2], Matrix2x3<f64>)> {
        let q = self.camera_point(p)?;
        Some((self.pixel(&q), self.projection_jacobian(&q)))
    }
}

/// Refines `fit` (from [`crate::fit::fit_landmarks`] with `fit_options`, on `landmarks`)
/// against `photo`, with the albedo and light of `photo_fit`.
pub fn refine_shape(
    model: &Model,
    photo: &LinearImage,
    landmarks: &[[f32; 2]],
    fit: &LandmarkFit,
    photo_fit: &PhotoFit,
    fit_options: &FitOptions,
    options: &RefineOptions,
) -> Result<Refinement, AgeError> {
    check_inputs(model, photo, landmarks, fit, options)?;
    let (w, h) = (photo.width, photo.height);
    let k_shape = fit.shape_coefficients.len();
    let k_expr = if model.expression.is_some() { fit.expression_coefficients.len() } else { 0 };
    let k = k_shape + k_expr;
    let n_pose = if options.refine_pose { 6 } else { 0 };
    let basis = Basis { model, k_shape, k_expr };
    let reg = DVector::from_fn(k, |i, _| {
        if i < k_shape {
            fit_options.regularisation as f64
        } else {
            fit_options.expression_regularisation as f64
        }
    });
    let view = ReducedView::new(photo, landmarks, options.photo_blur_px)?;
    let mut pose = Pose::from_camera(&fit.camera);

    let texture = model.texture.as_ref();
    let sigma_i = (photo_fit.image_rms as f64).max(1e-3);
    let image_scale = options.image_weight as f64 / (sigma_i * sigma_i);
    let observed: Vec<[f64; 2]> = landmarks.iter().map(|p| [p[0] as f64, p[1] as f64]).collect();
    let lm_weights = landmark_weights(landmarks);
    let on_face = sampled_triangles(model);
    let albedo = texture.map(|t| FittedAlbedo::new(t, &photo_fit.texture_coefficients)).transpose()?;

    let mut theta = DVector::from_iterator(
        k,
        fit.shape_coefficients.iter().chain(&fit.expression_coefficients[..k_expr]).map(|&v| v as f64),
    );
    let (mut rms_before, mut rms_after, mut n_samples) = (f32::NAN, f32::NAN, 0);
    for outer in 0..options.iterations {
        let (shape_c, expr_c) = (theta.rows(0, k_shape), theta.rows(k_shape, k_expr));
        let shape_c: Vec<f32> = shape_c.iter().map(|&v| v as f32).collect();
        let expr_c: Vec<f32> = expr_c.iter().map(|&v| v as f32).collect();
        let positions = fitted_positions(model, &shape_c, &expr_c);
        let triangles = &model.mesh.triangles;
        if triangles.iter().flatten().any(|&v| v as usize >= positions.len()) {
            return Err(AgeError::Invalid("the mesh's triangles refer to missing vertices".into()));
        }
        let prt = match (&model.prt, photo_fit.self_shadowing) {
            (Some(p), true) => Some(transfer_with_expression(p, &shape_c, &expr_c)?),
            _ => None,
        };
        let render = Render {
            basis: &basis,
            theta: &theta,
            positions: &positions,
            normals: vertex_normals(&positions, triangles),
            prt,
            raster: rasterize(&view.camera(&pose).project_all(&positions), triangles, view.ws, view.hs, true),
            albedo: albedo.as_ref(),
            light: &photo_fit.light.coefficients,
        };
        let picked = lattice_pixels(&render.raster, &sampled_pixels(&render.raster, &on_face), options.max_samples);
        let (points, colours) = render.samples(&picked);
        if points.len() < 27 {
            return Err(AgeError::Fit(format!("only {} face points visible for the shape refinement", points.len())));
        }
        n_samples = points.len();
        let lm_points: Vec<Point> =
            model.mesh.landmarks.iter().map(|&v| basis.point(&[(v as usize, 1.0)], &positions, &theta)).collect();
        let objective = Objective {
            points,
            colours,
            lm_points,
            observed: &observed,
            lm_weights: &lm_weights,
            view: &view,
            // Huber at 3 σ_I on the per-point colour error.
            huber: 3.0 * sigma_i,
            image_scale,
            reg: &reg,
            n_pose,
        };
        let Some((mut cost, rms)) = objective.evaluate(&pose, &theta) else {
            return Err(AgeError::Fit("the face went behind the camera in the shape refinement".into()));
        };
        if outer == 0 {
            rms_before = rms as f32;
        }
        rms_after = rms as f32;
        let p_all = n_pose + k;
        let mut mu = 1e-3;
        for _ in 0..options.steps {
            let Some((jtj, jtr)) = objective.normal_equations(&pose, &theta) else { break };
            let mut improved = false;
            for _ in 0..8 {
                let mut a = jtj.clone();
                for i in 0..p_all {
                    a[(i, i)] += mu * jtj[(i, i)].max(1e-9);
                }
                let Some(delta) = a.cholesky().map(|ch| ch.solve(&jtr)) else {
                    mu *= 10.0;
                    continue;
                };
                let candidate_pose = if n_pose > 0 { pose.apply(&delta.rows(0, 6).into_owned()) } else { pose };
                let candidate = &theta + delta.rows(n_pose, k);
                match objective.evaluate(&candidate_pose, &candidate) {
                    Some((c, r)) if c.is_finite() && c < cost => {
                        (pose, theta, cost, rms_after) = (candidate_pose, candidate, c, r as f32);
                        mu = (mu * 0.3).max(1e-9);
                        improved = true;
                        break;
                    }
                    _ => mu *= 10.0,
                }
            }
            if !improved {
                break;
            }
        }
    }

    // Landmark RMS of the refined fit (unweighted, full resolution).
    let shape_c: Vec<f32> = theta.rows(0, k_shape).iter().map(|&v| v as f32).collect();
    let expr_c: Vec<f32> = theta.rows(k_shape, k_expr).iter().map(|&v| v as f32).collect();
    let positions = fitted_positions(model, &shape_c, &expr_c);
    let camera = pose.camera(w, h);
    let mut sum = 0.0f64;
    for (&v, x) in model.mesh.landmarks.iter().zip(landmarks) {
        let u = camera.project(positions[v as usize]);
        sum += ((u[0] - x[0]) as f64).powi(2) + ((u[1] - x[1]) as f64).powi(2);
    }
    let rms_px = (sum / LANDMARK_COUNT as f64).sqrt() as f32;
    if !(rms_px.is_finite() && shape_c.iter().chain(&expr_c).all(|v| v.is_finite())) {
        return Err(AgeError::Fit("the shape refinement diverged".into()));
    }
    let mut expression_coefficients = expr_c;
    expression_coefficients.extend_from_slice(&fit.expression_coefficients[k_expr..]);
    Ok(Refinement {
        fit: LandmarkFit {
            camera,
            shape_coefficients: shape_c,
            expression_coefficients,
            rms_px,
            iterations: fit.iterations,
        },
        image_rms_before: rms_before,
        image_rms_after: rms_after,
        samples: n_samples,
    })
}

/// Refuses a photo of another size than the fit's, landmark sets of another count, and
/// options the refinement cannot run with.
fn check_inputs(
    model: &Model,
    photo: &LinearImage,
    landmarks: &[[f32; 2]],
    fit: &LandmarkFit,
    options: &RefineOptions,
) -> Result<(), AgeError> {
    let (w, h) = (photo.width, photo.height);
    if (w, h) != (fit.camera.width, fit.camera.height) || photo.pixels.len() != w as usize * h as usize {
        return Err(AgeError::Invalid(format!(
            "the photo is {w}×{h} pixels but the fit was made for {}×{}",
            fit.camera.width, fit.camera.height
        )));
    }
    if landmarks.len() != LANDMARK_COUNT || model.mesh.landmarks.len() != LANDMARK_COUNT {
        return Err(AgeError::Invalid(format!("the refinement needs {LANDMARK_COUNT} landmarks")));
    }
    if !(options.image_weight.is_finite() && options.image_weight >= 0.0)
        || options.max_samples < 27
        || !options.photo_blur_px.is_finite()
    {
        return Err(AgeError::Invalid(format!(
            "refinement needs a finite image weight ≥ 0, ≥ 27 samples and a finite blur, got {}, {} and {}",
            options.image_weight, options.max_samples, options.photo_blur_px
        )));
    }
    Ok(())
}

/// What the refinement compares with: the face's surroundings (the landmarks' box grown by
/// its larger side on every side: the whole head) reduced (area average) to the tuned
/// scale of `pixel_scale` and blurred. Window and resolution follow the face, not the
/// photo's frame, so a crop or a larger canvas of the same face refines alike, and a small
/// face in a large photo keeps its pixels. Area convention: pixel coordinates scale.
struct ReducedView {
    photo: ComparedPhoto,
    /// Size of the reduced photo.
    ws: u32,
    hs: u32,
    /// The window's top-left pixel in the photo, and the reduced pixels per photo pixel.
    origin: [f64; 2],
    sx: f64,
    sy: f64,
}

impl ReducedView {
    fn new(photo: &LinearImage, landmarks: &[[f32; 2]], blur_px: f32) -> Result<Self, AgeError> {
        let (w, h) = (photo.width, photo.height);
        let window = PixelWindow::around_points(landmarks, 1.0, w as usize, h as usize);
        if window.w < 2 || window.h < 2 {
            return Err(AgeError::Invalid(format!("the landmarks lie outside the {w}×{h} photo")));
        }
        let scale = 1.0 / pixel_scale(landmarks) as f64;
        let (ws, hs) =
            (((window.w as f64 * scale).round() as u32).max(1), ((window.h as f64 * scale).round() as u32).max(1));
        let small = ComparedPhoto::new(blurred(window.crop(photo).resized(ws, hs), blur_px));
        let (sx, sy) = (ws as f64 / window.w.max(1) as f64, hs as f64 / window.h.max(1) as f64);
        Ok(Self { photo: small, ws, hs, origin: [window.x0 as f64, window.y0 as f64], sx, sy })
    }

    /// A pixel of the photo in the reduced photo's pixels.
    fn to_small(&self, u: [f64; 2]) -> [f64; 2] {
        [(u[0] - self.origin[0]) * self.sx, (u[1] - self.origin[1]) * self.sy]
    }

    /// The camera of `pose` that renders into the reduced photo.
    fn camera(&self, pose: &Pose) -> crate::render::Camera {
        let mut cam = pose.camera(self.ws, self.hs);
        cam.focal *= self.sx as f32;
        let principal = self.to_small([cam.principal[0] as f64, cam.principal[1] as f64]);
        cam.principal = [principal[0] as f32, principal[1] as f32];
        cam
    }
}

/// One render of the current fit into the reduced photo: its raster, shading transfer
/// (MoMo-PRT or local) and albedo, which give each sampled surface point its predicted
/// colour, held fixed within the render.
struct Render<'a> {
    basis: &'a Basis<'a>,
    theta: &'a DVector<f64>,
    positions: &'a [[f32; 3]],
    normals: Vec<[f32; 3]>,
    prt: Option<Vec<Transfer>>,
    raster: Raster,
    albedo: Option<&'a FittedAlbedo>,
    light: &'a [[f32; 3]],
}

impl Render<'_> {
    /// The surface points seen at the `picked` pixels away from silhouettes and depth
    /// edges, and their predicted colours (albedo × shading).
    fn samples(&self, picked: &[usize]) -> (Vec<Point>, Vec<[f64; 3]>) {
        let (model, raster) = (self.basis.model, &self.raster);
        let triangles = &model.mesh.triangles;
        let margin = 2usize;
        let depth_edge = 0.5 * positions_extent(self.positions) / 20.0;
        let (wu, hu) = (raster.width as usize, raster.height as usize);
        let mut points = Vec::new();
        let mut colours = Vec::new();
        for &i in picked {
            let (x, y) = (i % wu, i / wu);
            if x < margin || y < margin || x + margin >= wu || y + margin >= hu {
                continue;
            }
            let d = raster.depth[i];
            let edge = [(-1isize, 0isize), (1, 0), (0, -1), (0, 1)].iter().any(|&(dx, dy)| {
                let j =
                    (y as isize + dy * margin as isize) as usize * wu + (x as isize + dx * margin as isize) as usize;
                !raster.covered(j) || (raster.depth[j] - d).abs() > depth_edge as f32
            });
            if edge {
                continue;
            }
            let tr = match &self.prt {
                Some(p) => raster.interpolate(i, triangles, p),
                None => raster.interpolate(i, triangles, &self.normals).and_then(|n| {
                    let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                    (len > 0.0).then(|| local_transfer(&[n.map(|v| v / len)])[0])
                }),
            };
            let Some(tr) = tr else { continue };
            let shade: [f64; 3] =
                std::array::from_fn(|ch| tr.iter().zip(self.light).map(|(t, l)| *t as f64 * l[ch] as f64).sum());
            let albedo: [f64; 3] = match self.albedo {
                Some(albedo) => {
                    let Some(uv) = raster.interpolate(i, &model.mesh.uv_triangles, &model.mesh.uvs) else { continue };
                    let Some(a) = albedo.at(uv) else { continue };
                    a.map(f64::from)
                }
                None => [1.0; 3],
            };
            let corners = triangles[raster.triangle[i] as usize];
            let b = raster.bary[i];
            let corners: Vec<(usize, f64)> = (0..3).map(|c| (corners[c] as usize, b[c] as f64)).collect();
            points.push(self.basis.point(&corners, self.positions, self.theta));
            colours.push(std::array::from_fn::<f64, 3, _>(|ch| albedo[ch] * shade[ch]));
        }
        (points, colours)
    }
}

/// The energy of one render (see the module): the sampled points' robust colour error, the
/// landmarks' weighted px² and the coefficients' prior.
struct Objective<'a> {
    points: Vec<Point>,
    colours: Vec<[f64; 3]>,
    lm_points: Vec<Point>,
    observed: &'a [[f64; 2]],
    lm_weights: &'a [f64],
    view: &'a ReducedView,
    huber: f64,
    image_scale: f64,
    reg: &'a DVector<f64>,
    /// Pose parameters refined (6 or 0), ahead of the coefficients.
    n_pose: usize,
}

impl Objective<'_> {
    /// The energy at `pose` and coefficients `theta`, and the points' plain RMS colour
    /// error; None when a point goes behind the camera.
    fn evaluate(&self, pose: &Pose, theta: &DVector<f64>) -> Option<(f64, f64)> {
        let huber = self.huber;
        let mut image = 0.0;
        let mut plain = 0.0;
        for (pt, a) in self.points.iter().zip(&self.colours) {
            let p = pt.p0 + &pt.basis * theta;
            let (u, _) = pose.project(&p)?;
            let r2 = match self.view.photo.sample(self.view.to_small(u)) {
                Some((v, _)) => (0..3).map(|ch| (v[ch] - a[ch]).powi(2)).sum::<f64>(),
                None => 9.0 * huber * huber,
            };
            plain += r2;
            let r = r2.sqrt();
            image += if r <= huber { r2 } else { huber * (2.0 * r - huber) };
        }
        let image = self.image_scale * image / (3 * self.points.len()) as f64;
        let mut lm = 0.0;
        for ((pt, x), wl) in self.lm_points.iter().zip(self.observed).zip(self.lm_weights) {
            let (u, _) = pose.project(&(pt.p0 + &pt.basis * theta))?;
            lm += wl * ((x[0] - u[0]).powi(2) + (x[1] - u[1]).powi(2));
        }
        Some((image + lm + theta.component_mul(self.reg).dot(theta), (plain / (3 * self.points.len()) as f64).sqrt()))
    }

    /// The Gauss–Newton normal equations `JᵀJ δ = Jᵀr` (with the prior's curvature and
    /// gradient) at `pose` and `theta`, pose parameters first; None when a point goes
    /// behind the camera.
    fn normal_equations(&self, pose: &Pose, theta: &DVector<f64>) -> Option<(DMatrix<f64>, DVector<f64>)> {
        let (n_pose, k) = (self.n_pose, theta.len());
        let p_all = n_pose + k;
        let (sx, sy) = (self.view.sx, self.view.sy);
        let mut jtj = DMatrix::<f64>::zeros(p_all, p_all);
        let mut jtr = DVector::<f64>::zeros(p_all);
        let mut row = DMatrix::<f64>::zeros(3, p_all);
        let image_w = self.image_scale / (3 * self.points.len()) as f64;
        let mut accumulate = |pt: &Point, jp: &Matrix2x3<f64>, left: &DMatrix<f64>, r: &DVector<f64>, wt: f64| {
            // d pixel/d params = Jπ [−R[p]×, I, R B]; `left` maps pixels to residuals.
            let p = pt.p0 + &pt.basis * theta;
            let jq_rb = pose.rotation * &pt.basis;
            let lj = left * DMatrix::from_column_slice(2, 3, jp.as_slice());
            let rows = left.nrows();
            row.resize_mut(rows, p_all, 0.0);
            if n_pose > 0 {
                let jrot = -pose.rotation * p.cross_matrix();
                for a in 0..rows {
                    for c in 0..3 {
                        row[(a, c)] = (0..3).map(|m| lj[(a, m)] * jrot[(m, c)]).sum();
                        row[(a, 3 + c)] = lj[(a, c)];
                    }
                }
            }
            let jb = &lj * jq_rb;
            row.view_mut((0, n_pose), (rows, k)).copy_from(&jb);
            jtj.gemm_tr(wt, &row, &row, 1.0);
            jtr.gemv_tr(wt, &row, r, 1.0);
        };
        for (pt, a) in self.points.iter().zip(&self.colours) {
            let p = pt.p0 + &pt.basis * theta;
            let (u, jp) = pose.project(&p)?;
            let Some((v, g)) = self.view.photo.sample(self.view.to_small(u)) else { continue };
            let r = DVector::from_fn(3, |ch, _| v[ch] - a[ch]);
            let rn = r.norm();
            let robust = if rn <= self.huber { 1.0 } else { self.huber / rn };
            // ∂I/∂u_full = ∂I/∂u_small · diag(sx, sy).
            let left = DMatrix::from_fn(3, 2, |ch, c| g[ch][c] * if c == 0 { sx } else { sy });
            accumulate(pt, &jp, &left, &(-r), image_w * robust);
        }
        for ((pt, x), &wl) in self.lm_points.iter().zip(self.observed).zip(self.lm_weights) {
            let p = pt.p0 + &pt.basis * theta;
            let (u, jp) = pose.project(&p)?;
            let r = DVector::from_vec(vec![x[0] - u[0], x[1] - u[1]]);
            accumulate(pt, &jp, &DMatrix::identity(2, 2), &r, wl);
        }
        // Prior gradient and curvature on the coefficients.
        for i in 0..k {
            jtj[(n_pose + i, n_pose + i)] += self.reg[i];
            jtr[n_pose + i] -= self.reg[i] * theta[i];
        }
        Some((jtj, jtr))
    }
}

/// The photo blurred by a Gaussian of `sigma` pixels (as it is for `sigma` ≤ 0).
fn blurred(image: LinearImage, sigma: f32) -> LinearImage {
    if sigma <= 0.0 {
        return image;
    }
    let (w, h) = (image.width as usize, image.height as usize);
    let pixels = gaussian_blur_at(|x, y| image.pixels[y * w + x], w, h, sigma, &vec![true; w * h]);
    LinearImage { pixels, ..image }
}

/// Largest side of the bounding box.
fn positions_extent(p: &[[f32; 3]]) -> f64 {
    bounding_sides(p).iter().map(|&s| s as f64).fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::example_model;
    use crate::fit::fit_landmarks;
    use crate::fit_photo::{fit_photometric, PhotoFitOptions};
    use crate::model_space::{instance, positions};
    use crate::render::Camera;
    use crate::render::ShLight;

    const SIZE: u32 = 384;

    fn camera() -> Camera {
        let mut c = Camera::frontal(60.0, 2.0 * SIZE as f32, SIZE, SIZE);
        c.rotation = Rotation3::from_euler_angles(0.08, 0.2, 0.0).matrix().cast::<f32>() * c.rotation;
        c
    }

    fn light() -> ShLight {
        ShLight::ambient([0.25, 0.22, 0.2]).add(&ShLight::directional([0.7, 0.4, 0.6], [1.4, 1.3, 1.2]))
    }

    /// Albedo 1 under a side light on a dark background.
    fn render(model: &Model, c: &[f32]) -> LinearImage {
        let shape = positions(&instance(&model.shape, c));
        let normals = vertex_normals(&shape, &model.mesh.triangles);
        let raster = rasterize(&camera().project_all(&shape), &model.mesh.triangles, SIZE, SIZE, true);
        let mut image = LinearImage::filled(SIZE, SIZE, [0.05, 0.05, 0.08]);
        for (i, px) in image.pixels.iter_mut().enumerate() {
            if let Some(n) = raster.interpolate(i, &model.mesh.triangles, &normals) {
                let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                *px = light().shade(n.map(|v| v / l));
            }
        }
        image
    }

    /// The landmarks of the render of `truth`, too wide by 6 % and jittered by 1 px.
    fn wide_landmarks(model: &Model, truth: &[f32]) -> Vec<[f32; 2]> {
        let shape = positions(&instance(&model.shape, truth));
        model
            .mesh
            .landmarks
            .iter()
            .enumerate()
            .map(|(l, &v)| {
                let p = camera().project(shape[v as usize]);
                let jitter = if l % 2 == 0 { 1.0 } else { -1.0 };
                [SIZE as f32 * 0.5 + 1.06 * (p[0] - SIZE as f32 * 0.5) + jitter, p[1] - jitter]
            })
            .collect()
    }

    fn shape_error(model: &Model, a: &[f32], b: &[f32]) -> f32 {
        let (x, y) = (instance(&model.shape, a), instance(&model.shape, b));
        (x.iter().zip(&y).map(|(p, q)| (p - q).powi(2)).sum::<f32>() / (x.len() / 3) as f32).sqrt()
    }

    #[test]
    fn refinement_lowers_image_and_shape_error_of_a_render() {
        let model = example_model();
        let truth = [1.2f32, -1.0];
        let photo = render(&model, &truth);
        // The landmark fit is off: the landmarks are too wide.
        let landmarks = wide_landmarks(&model, &truth);
        let fit_options = FitOptions { regularisation: 4.0, ..FitOptions::default() };
        let lf = fit_landmarks(&model, &landmarks, SIZE, SIZE, &fit_options).unwrap();
        let photo_options = PhotoFitOptions { use_prt: false, ..PhotoFitOptions::default() };
        let pf = fit_photometric(&model, &photo, &lf, &photo_options).unwrap();
        let options = RefineOptions::default();
        let refined = refine_shape(&model, &photo, &landmarks, &lf, &pf, &fit_options, &options).unwrap();
        let pf2 = fit_photometric(&model, &photo, &refined.fit, &photo_options).unwrap();
        let (e0, e1) = (
            shape_error(&model, &lf.shape_coefficients, &truth),
            shape_error(&model, &refined.fit.shape_coefficients, &truth),
        );
        eprintln!(
            "shape error {e0:.4} → {e1:.4} cm (c {:?} → {:?}, truth {truth:?}); sampled image rms {:.4} → {:.4}; \
             photometric image rms {:.4} → {:.4}; {} samples; landmark rms {:.2} → {:.2} px",
            lf.shape_coefficients,
            refined.fit.shape_coefficients,
            refined.image_rms_before,
            refined.image_rms_after,
            pf.image_rms,
            pf2.image_rms,
            refined.samples,
            lf.rms_px,
            refined.fit.rms_px
        );
        assert!(refined.image_rms_after < refined.image_rms_before);
        assert!(pf2.image_rms < pf.image_rms, "image rms {} → {}", pf.image_rms, pf2.image_rms);
        assert!(e1 < 0.6 * e0, "shape error {e0} → {e1}");
        // Deterministic.
        assert_eq!(refine_shape(&model, &photo, &landmarks, &lf, &pf, &fit_options, &options).unwrap(), refined);
    }

    #[test]
    fn a_crop_that_keeps_the_head_is_refined_like_the_whole_canvas() {
        // The render inside a 1536×1200 canvas of its background colour at (700, 500),
        // and the crop of the canvas to the face's surroundings (the landmarks' box grown
        // by its size on every side). The fits follow the face, and the refinement looks
        // at those surroundings at the face's own scale, so both refine alike. (Reducing
        // the whole canvas to 512 px, as before, saw the face at a third of its pixels.)
        // A crop that cuts into the surroundings changes what is compared: its reduced
        // raster, and so the pixel lattice the samples sit on, is another.
        let model = example_model();
        let truth = [1.2f32, -1.0];
        let photo = render(&model, &truth);
        let (ox, oy) = (700u32, 500u32);
        let mut canvas = LinearImage::filled(1536, 1200, [0.05, 0.05, 0.08]);
        for y in 0..SIZE {
            for x in 0..SIZE {
                canvas.set(x + ox, y + oy, photo.get(x, y));
            }
        }
        let on_canvas: Vec<[f32; 2]> =
            wide_landmarks(&model, &truth).iter().map(|p| [p[0] + ox as f32, p[1] + oy as f32]).collect();
        let window = PixelWindow::around_points(&on_canvas, 1.0, 1536, 1200);
        assert!(window.w < 1536 && window.h < 1200, "the crop must be smaller than the canvas: {window:?}");
        let crop = window.crop(&canvas);
        let in_crop: Vec<[f32; 2]> =
            on_canvas.iter().map(|p| [p[0] - window.x0 as f32, p[1] - window.y0 as f32]).collect();
        let (a, b) = (refined_coefficients(&model, &crop, &in_crop), refined_coefficients(&model, &canvas, &on_canvas));
        let apart = largest_difference(&a, &b);
        eprintln!("crop {a:?}, canvas {b:?}: {apart} σ apart");
        assert!(apart < 1e-4, "crop {a:?}, canvas {b:?}");
    }

    /// The refined shape and expression coefficients of `photo` from `landmarks`.
    fn refined_coefficients(model: &Model, photo: &LinearImage, landmarks: &[[f32; 2]]) -> Vec<f32> {
        let fit_options = FitOptions { regularisation: 4.0, ..FitOptions::default() };
        let lf = fit_landmarks(model, landmarks, photo.width, photo.height, &fit_options).unwrap();
        let pf = fit_photometric(model, photo, &lf, &PhotoFitOptions { use_prt: false, ..PhotoFitOptions::default() })
            .unwrap();
        let fit = refine_shape(model, photo, landmarks, &lf, &pf, &fit_options, &RefineOptions::default()).unwrap().fit;
        fit.shape_coefficients.iter().chain(&fit.expression_coefficients).copied().collect()
    }

    fn largest_difference(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    #[test]
    fn a_landmark_nudge_barely_moves_the_refined_fit() {
        // Every landmark moved by 0.001 px. The refinement used to pick a new set of
        // pixels whenever one joined the face region, read the photo's slope where it
        // jumps and hop between re-renders: such a nudge moved this fit by 0.10 σ and
        // FG-NET fits by up to 0.59 σ.
        let model = example_model();
        let truth = [1.2f32, -1.0];
        let photo = render(&model, &truth);
        let landmarks = wide_landmarks(&model, &truth);
        let nudged: Vec<[f32; 2]> = landmarks.iter().map(|p| [p[0] + 0.001, p[1] + 0.001]).collect();
        let (a, b) = (refined_coefficients(&model, &photo, &landmarks), refined_coefficients(&model, &photo, &nudged));
        let moved = largest_difference(&a, &b);
        eprintln!("refined {a:?}, nudged {b:?}: moved by {moved} σ");
        assert!(moved < 2e-3, "a 0.001 px nudge moved the refined fit by {moved} σ");
    }

    #[test]
    fn landmarks_outside_the_photo_are_an_error() {
        let model = example_model();
        let photo = render(&model, &[0.0, 0.0]);
        let landmarks = wide_landmarks(&model, &[0.0, 0.0]);
        let fit_options = FitOptions::default();
        let lf = fit_landmarks(&model, &landmarks, SIZE, SIZE, &fit_options).unwrap();
        let pf =
            fit_photometric(&model, &photo, &lf, &PhotoFitOptions { use_prt: false, ..PhotoFitOptions::default() })
                .unwrap();
        let far: Vec<[f32; 2]> = landmarks.iter().map(|p| [p[0] + 5000.0, p[1]]).collect();
        let err = refine_shape(&model, &photo, &far, &lf, &pf, &fit_options, &RefineOptions::default()).unwrap_err();
        assert!(err.to_string().contains("outside"), "{err}");
    }
}
