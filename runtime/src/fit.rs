//! First fit of pose and shape to the 68 iBUG landmarks of a photo (the landmark stage of
//! the model fit of thesis §3.2).
//!
//! Cost, in pixels²:
//! `Σ_l w_l ‖x_l − π(R (m_l + B_l c) + t)‖² + regularisation · ‖c‖²`
//! where `m_l + B_l c` is landmark vertex `l` of the shape instance (only the 68 landmark
//! vertices are ever evaluated), `π` the perspective [`Camera`] projection, and `w_l = 1`
//! except on the jaw contour (iBUG 0–16) where `w_l = JAW_WEIGHT`, both divided by the
//! square of [`pixel_scale`] (pixels of a face no larger than [`REFERENCE_SPREAD_PX`]).
//!
//! Start: a closed-form scaled-orthographic (affine) fit of the mean landmarks, converted
//! into a perspective camera at the guessed focal length and principal point of the
//! photo's [`Framing`] (by default a crop's: both follow the landmarks' box). Then
//! alternate (a) Levenberg–Marquardt on rotation (axis-angle increments), translation and
//! log focal length with the shape fixed, and (b) the regularised linear least squares
//! for the coefficients with the camera fixed, linearising the projection per landmark.

use crate::error::AgeError;
use crate::pixel_window::PointBox;
use crate::render::Camera;
use faceage_formats::model::Model;
use nalgebra::{DMatrix, DVector, Matrix2x3, Matrix3, Matrix4, Rotation3, SMatrix, SVector, Vector3, Vector4};

/// The iBUG / Multi-PIE landmark count.
pub const LANDMARK_COUNT: usize = 68;

/// Weight of the jaw-contour landmarks (iBUG 0–16) relative to the inner ones. Detectors
/// place them on the silhouette, which slides over the surface as the head turns, so they
/// do not sit on fixed vertices: 0.25 treats their error as twice as large (in σ).
pub const JAW_WEIGHT: f64 = 0.25;

/// Landmark spread (RMS distance of the 68 landmarks from their centroid, pixels) up to
/// which the pixel-based settings of the fits and of the ageing hold as given. They were
/// tuned on FG-NET, whose faces spread 58–157 px. A larger face (a 12-megapixel portrait's
/// spreads about 800 px) is treated as if reduced to this size: its landmark errors count in
/// pixels of that size, and the ageing's smoothing widths grow with it, so the fit and the
/// smooth changes do not depend on the photo's resolution.
pub const REFERENCE_SPREAD_PX: f32 = 160.0;

/// The centres of the two eyes' outlines of 68 iBUG landmarks (points 36–41, the image's
/// left eye, and 42–47), or `None` with fewer than 48 points.
pub(crate) fn eye_centres(landmarks: &[[f32; 2]]) -> Option<([f32; 2], [f32; 2])> {
    if landmarks.len() < 48 {
        return None;
    }
    let centre = |r: std::ops::Range<usize>| {
        let n = r.len() as f32;
        r.fold([0.0f32; 2], |c, i| [c[0] + landmarks[i][0] / n, c[1] + landmarks[i][1] / n])
    };
    Some((centre(36..42), centre(42..48)))
}

/// How many of the photo's pixels make one pixel of the tuned scale: the landmarks'
/// spread over [`REFERENCE_SPREAD_PX`], at least 1.
pub fn pixel_scale(landmarks: &[[f32; 2]]) -> f32 {
    let n = landmarks.len().max(1) as f32;
    let centre = landmarks.iter().fold([0.0f32; 2], |c, p| [c[0] + p[0] / n, c[1] + p[1] / n]);
    let spread =
        (landmarks.iter().map(|p| (p[0] - centre[0]).powi(2) + (p[1] - centre[1]).powi(2)).sum::<f32>() / n).sqrt();
    if spread.is_finite() {
        (spread / REFERENCE_SPREAD_PX).max(1.0)
    } else {
        1.0
    }
}

/// Per-landmark weights of the px² costs: [`JAW_WEIGHT`] on the jaw contour, 1 elsewhere,
/// divided by the square of [`pixel_scale`] so that errors count in pixels of the tuned scale.
pub(crate) fn landmark_weights(landmarks: &[[f32; 2]]) -> Vec<f64> {
    let scale = pixel_scale(landmarks) as f64;
    (0..LANDMARK_COUNT).map(|l| (if l <= 16 { JAW_WEIGHT } else { 1.0 }) / (scale * scale)).collect()
}

/// How far the focal-length prior pulls towards the initial guess: the cost of a factor-e
/// change of focal length, in px². Weak; it only keeps the nearly affine case (focal and
/// distance trading off against each other) from drifting.
const FOCAL_PRIOR_PX2: f64 = 1.0;

/// The initial focal length of a crop, in units of the landmarks' box's larger side. 2.7 is
/// the median of `1.5 · max(width, height)` over FG-NET's photos, the guess of
/// [`Framing::WholeFrame`], which all photos had before.
const FOCAL_PER_FACE_SIZE: f64 = 2.7;

/// The initial focal length of a whole camera frame, in units of its longer side (a normal
/// lens: about 37° across the longer side).
const FOCAL_PER_FRAME_SIDE: f64 = 1.5;

/// What a photo's frame says about its camera: where the fit's camera starts, and which
/// focal length its prior pulls towards.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Framing {
    /// A crop (the default; most portraits are): the frame says nothing about the lens. The
    /// optical axis goes through the centre of the landmarks' box and the focal length
    /// starts at `FOCAL_PER_FACE_SIZE` box sizes, so cropping or padding a photo moves the
    /// fit with the face instead of changing it.
    #[default]
    Crop,
    /// A camera's whole, uncropped frame: the optical axis goes through the photo's centre
    /// and the focal length starts at `FOCAL_PER_FRAME_SIDE` times its longer side. A
    /// face far off the centre is then seen obliquely, as the camera saw it.
    WholeFrame,
}

impl Framing {
    /// The initial focal length and the principal point, in pixels.
    fn camera_guess(self, landmarks: &[[f32; 2]], width: u32, height: u32) -> (f64, [f64; 2]) {
        match self {
            Framing::Crop => {
                let landmark_box = PointBox::of(landmarks);
                let size = landmark_box.larger_side().max(1.0) as f64;
                let [cx, cy] = landmark_box.centre();
                (FOCAL_PER_FACE_SIZE * size, [cx as f64, cy as f64])
            }
            Framing::WholeFrame => {
                (FOCAL_PER_FRAME_SIDE * width.max(height) as f64, [width as f64 * 0.5, height as f64 * 0.5])
            }
        }
    }
}

/// Tuning of [`fit_landmarks`].
#[derive(Clone, Debug, PartialEq)]
pub struct FitOptions {
    /// Shape components to fit (clamped to what the model has). Default 20.
    pub shape_components: usize,
    /// Tikhonov weight on `‖c‖²`, in px² per σ²: moving one coefficient by one standard
    /// deviation costs as much as this squared reprojection error. With the N(0, 1) prior
    /// of the model this is the MAP fit for landmark noise of variance `regularisation` px²
    /// per coordinate, so the default 1.0 assumes detector noise of about 1 px (pixels of
    /// the tuned scale: [`pixel_scale`] of them on a larger face).
    pub regularisation: f32,
    /// Camera/shape alternations. Default 8.
    pub iterations: usize,
    /// Estimate the focal length; when false it stays at the guess of `framing`.
    pub fit_focal: bool,
    /// Whether the photo is a crop (default) or a camera's whole frame.
    pub framing: Framing,
    /// Expression components fitted jointly with the shape (clamped to what the model
    /// has; 0 without an expression model). Default 10.
    pub expression_components: usize,
    /// Tikhonov weight on the expression coefficients, in px² per σ², like
    /// `regularisation`. Default 1.0.
    pub expression_regularisation: f32,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            shape_components: 20,
            regularisation: 1.0,
            iterations: 8,
            fit_focal: true,
            framing: Framing::Crop,
            expression_components: 10,
            expression_regularisation: 1.0,
        }
    }
}

/// The result of [`fit_landmarks`].
#[derive(Clone, Debug, PartialEq)]
pub struct LandmarkFit {
    pub camera: Camera,
    /// Shape coefficients in standard deviations (length = fitted component count).
    pub shape_coefficients: Vec<f32>,
    /// Expression coefficients in σ (empty when the model has no expression model or
    /// `expression_components` is 0).
    pub expression_coefficients: Vec<f32>,
    /// Root mean square of the unweighted per-landmark reprojection distance, in pixels.
    pub rms_px: f32,
    /// Alternations performed (may stop before `options.iterations` once converged).
    pub iterations: usize,
}

/// The 68 landmark vertices of the shape and expression model: `p_l(c) = mean_l + basis_l · c`
/// with `c` the shape coefficients followed by the expression coefficients.
struct LandmarkModel {
    mean: Vec<Vector3<f64>>,
    /// Per landmark a 3×K matrix whose column i is `std_dev_i · U_i` at that vertex.
    basis: Vec<DMatrix<f64>>,
    k: usize,
    /// How many of the `k` columns are shape (the rest are expression).
    k_shape: usize,
}

/// Usable components of a linear model.
fn available(m: &faceage_formats::model::LinearModel) -> usize {
    m.components.len().checked_div(m.dim as usize).unwrap_or(0).min(m.std_dev.len())
}

impl LandmarkModel {
    fn new(model: &Model, k_wanted: usize, ke_wanted: usize) -> Result<Self, AgeError> {
        let shape = &model.shape;
        let dim = shape.dim as usize;
        let ids = &model.mesh.landmarks;
        if ids.len() != LANDMARK_COUNT {
            return Err(AgeError::Invalid(format!(
                "the model has {} landmark vertices, the fit needs {LANDMARK_COUNT}",
                ids.len()
            )));
        }
        if shape.mean.len() < dim {
            return Err(AgeError::Invalid(format!(
                "the shape model's mean has {} values for dimension {dim}",
                shape.mean.len()
            )));
        }
        let k_shape = k_wanted.min(available(shape));
        let expression = model.expression.as_ref().filter(|e| e.dim == shape.dim && e.mean.len() >= dim);
        let ke = expression.map_or(0, |e| ke_wanted.min(available(e)));
        let k = k_shape + ke;
        let mut mean = Vec::with_capacity(LANDMARK_COUNT);
        let mut basis = Vec::with_capacity(LANDMARK_COUNT);
        for (l, &id) in ids.iter().enumerate() {
            let o = 3 * id as usize;
            if id >= model.mesh.vertex_count || o + 3 > dim {
                return Err(AgeError::Invalid(format!(
                    "landmark {l} is vertex {id}, outside the model's {} vertices",
                    model.mesh.vertex_count.min((dim / 3) as u32)
                )));
            }
            let mut m = Vector3::new(shape.mean[o] as f64, shape.mean[o + 1] as f64, shape.mean[o + 2] as f64);
            let b = DMatrix::from_fn(3, k, |a, i| match expression {
                Some(e) if i >= k_shape => {
                    let j = i - k_shape;
                    e.components[j * dim + o + a] as f64 * e.std_dev[j] as f64
                }
                _ => shape.components[i * dim + o + a] as f64 * shape.std_dev[i] as f64,
            });
            if let Some(e) = expression {
                m += Vector3::new(e.mean[o] as f64, e.mean[o + 1] as f64, e.mean[o + 2] as f64);
            }
            if !m.iter().chain(b.iter()).all(|v| v.is_finite()) {
                return Err(AgeError::Invalid(format!("the shape model is not finite at landmark {l}")));
            }
            mean.push(m);
            basis.push(b);
        }
        Ok(Self { mean, basis, k, k_shape })
    }

    fn points(&self, c: &DVector<f64>) -> Vec<Vector3<f64>> {
        self.mean.iter().zip(&self.basis).map(|(m, b)| if self.k == 0 { *m } else { m + b * c }).collect()
    }
}

/// Perspective camera in f64 while fitting (also [`crate::fit_refine`]'s).
#[derive(Clone, Copy)]
pub(crate) struct Pose {
    pub(crate) rotation: Matrix3<f64>,
    pub(crate) translation: Vector3<f64>,
    pub(crate) focal: f64,
    pub(crate) principal: [f64; 2],
}

impl Pose {
    pub(crate) fn from_camera(camera: &Camera) -> Pose {
        Pose {
            rotation: camera.rotation.cast::<f64>(),
            translation: camera.translation.cast::<f64>(),
            focal: camera.focal as f64,
            principal: [camera.principal[0] as f64, camera.principal[1] as f64],
        }
    }

    pub(crate) fn camera(&self, width: u32, height: u32) -> Camera {
        Camera {
            rotation: self.rotation.cast::<f32>(),
            translation: self.translation.cast::<f32>(),
            focal: self.focal as f32,
            principal: [self.principal[0] as f32, self.principal[1] as f32],
            width,
            height,
        }
    }

    /// Camera-space point, or `None` behind the camera.
    pub(crate) fn camera_point(&self, p: &Vector3<f64>) -> Option<Vector3<f64>> {
        let q = self.rotation * p + self.translation;
        (q.z > 1e-9).then_some(q)
    }

    pub(crate) fn pixel(&self, q: &Vector3<f64>) -> [f64; 2] {
        [self.focal * q.x / q.z + self.principal[0], self.focal * q.y / q.z + self.principal[1]]
    }

    /// ∂pixel/∂q for camera-space point q.
    pub(crate) fn projection_jacobian(&self, q: &Vector3<f64>) -> Matrix2x3<f64> {
        let iz = 1.0 / q.z;
        let f = self.focal;
        Matrix2x3::new(f * iz, 0.0, -f * q.x * iz * iz, 0.0, f * iz, -f * q.y * iz * iz)
    }

    /// Weighted squared reprojection cost, `None` when a landmark is behind the camera.
    fn cost(&self, points: &[Vector3<f64>], observed: &[[f64; 2]], weights: &[f64]) -> Option<f64> {
        let mut sum = 0.0;
        for ((p, x), w) in points.iter().zip(observed).zip(weights) {
            let u = self.pixel(&self.camera_point(p)?);
            sum += w * ((x[0] - u[0]).powi(2) + (x[1] - u[1]).powi(2));
        }
        Some(sum)
    }
}

/// Fits pose, focal length and the first `options.shape_components` shape coefficients to
/// 68 iBUG landmarks given in pixels of a `width × height` photo.
pub fn fit_landmarks(
    model: &Model,
    landmarks: &[[f32; 2]],
    width: u32,
    height: u32,
    options: &FitOptions,
) -> Result<LandmarkFit, AgeError> {
    if landmarks.len() != LANDMARK_COUNT {
        return Err(AgeError::Invalid(format!("the fit needs {LANDMARK_COUNT} landmarks, got {}", landmarks.len())));
    }
    if let Some(l) = landmarks.iter().position(|p| !(p[0].is_finite() && p[1].is_finite())) {
        return Err(AgeError::Invalid(format!("landmark {l} is not finite: {:?}", landmarks[l])));
    }
    if width == 0 || height == 0 {
        return Err(AgeError::Invalid(format!("the photo is {width}×{height} pixels")));
    }
    for (name, value) in
        [("regularisation", options.regularisation), ("expression regularisation", options.expression_regularisation)]
    {
        if !(value.is_finite() && value >= 0.0) {
            return Err(AgeError::Invalid(format!("fit {name} must be finite and ≥ 0, got {value}")));
        }
    }
    let lm = LandmarkModel::new(model, options.shape_components, options.expression_components)?;
    let reg = DVector::from_fn(lm.k, |i, _| {
        if i < lm.k_shape {
            options.regularisation as f64
        } else {
            options.expression_regularisation as f64
        }
    });
    let observed: Vec<[f64; 2]> = landmarks.iter().map(|p| [p[0] as f64, p[1] as f64]).collect();
    let weights = landmark_weights(landmarks);

    let (focal0, principal) = options.framing.camera_guess(landmarks, width, height);
    let mut c = DVector::<f64>::zeros(lm.k);
    let mut pose = initial_pose(&lm.points(&c), &observed, &weights, focal0, principal)?;

    let mut previous = f64::INFINITY;
    let mut done = 0;
    for _ in 0..options.iterations {
        done += 1;
        let points = lm.points(&c);
        pose = refine_pose(pose, &points, &observed, &weights, focal0, options.fit_focal);
        if lm.k > 0 {
            c = fit_shape(&lm, &pose, &c, &observed, &weights, &reg)?;
        }
        let total = pose
            .cost(&lm.points(&c), &observed, &weights)
            .ok_or_else(|| AgeError::Fit("a landmark ended up behind the camera".into()))?
            + c.component_mul(&reg).dot(&c);
        // Converged: the alternation no longer changes the cost noticeably.
        if previous - total < 1e-7 * previous.max(1.0) {
            break;
        }
        previous = total;
    }

    let points = lm.points(&c);
    let mut sum = 0.0;
    for (p, x) in points.iter().zip(&observed) {
        let q = pose.camera_point(p).ok_or_else(|| AgeError::Fit("a landmark ended up behind the camera".into()))?;
        let u = pose.pixel(&q);
        sum += (x[0] - u[0]).powi(2) + (x[1] - u[1]).powi(2);
    }
    let rms_px = (sum / LANDMARK_COUNT as f64).sqrt() as f32;
    let camera = Pose { principal, ..pose }.camera(width, height);
    if !(rms_px.is_finite() && camera.focal.is_finite() && camera.focal > 0.0) {
        return Err(AgeError::Fit("the landmark fit diverged".into()));
    }
    let coefficients: Vec<f32> = c.iter().map(|&v| v as f32).collect();
    let (shape, expression) = coefficients.split_at(lm.k_shape);
    Ok(LandmarkFit {
        camera,
        shape_coefficients: shape.to_vec(),
        expression_coefficients: expression.to_vec(),
        rms_px,
        iterations: done,
    })
}

/// Closed-form scaled-orthographic start: `x ≈ A (X − X̄) + b`, with the rows of A the first
/// two rows of a rotation times `focal / depth`.
fn initial_pose(
    points: &[Vector3<f64>],
    observed: &[[f64; 2]],
    weights: &[f64],
    focal: f64,
    principal: [f64; 2],
) -> Result<Pose, AgeError> {
    let wsum: f64 = weights.iter().sum();
    let centroid = points.iter().zip(weights).map(|(p, w)| p * *w).sum::<Vector3<f64>>() / wsum;
    let mut ata = Matrix4::<f64>::zeros();
    let mut atb = [Vector4::<f64>::zeros(); 2];
    for ((p, x), &w) in points.iter().zip(observed).zip(weights) {
        let d = p - centroid;
        let a = Vector4::new(d.x, d.y, d.z, 1.0);
        ata += a * a.transpose() * w;
        for r in 0..2 {
            atb[r] += a * (w * x[r]);
        }
    }
    let chol = ata
        .cholesky()
        .ok_or_else(|| AgeError::Fit("the model's landmark vertices are degenerate (coplanar or repeated)".into()))?;
    let rows = [chol.solve(&atb[0]), chol.solve(&atb[1])];
    let r1 = Vector3::new(rows[0][0], rows[0][1], rows[0][2]);
    let r2 = Vector3::new(rows[1][0], rows[1][1], rows[1][2]);
    let scale = 0.5 * (r1.norm() + r2.norm());
    if !(scale.is_finite() && scale > 0.0) {
        return Err(AgeError::Fit("the landmarks do not determine a camera (all in one spot?)".into()));
    }
    let (u1, u2) = (r1 / r1.norm(), r2 / r2.norm());
    let r3 = u1.cross(&u2);
    let near = Matrix3::from_rows(&[u1.transpose(), u2.transpose(), (r3 / r3.norm()).transpose()]);
    let rotation =
        nearest_rotation(&near).ok_or_else(|| AgeError::Fit("the landmarks do not determine a rotation".into()))?;
    let depth = focal / scale;
    let b = [rows[0][3], rows[1][3]];
    // The centroid sits at `depth` on the ray through its projection b.
    let centre_cam = Vector3::new((b[0] - principal[0]) / focal * depth, (b[1] - principal[1]) / focal * depth, depth);
    let translation = centre_cam - rotation * centroid;
    Ok(Pose { rotation, translation, focal, principal })
}

/// The rotation closest to `m` in the Frobenius norm.
fn nearest_rotation(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut r = u * v_t;
    if r.determinant() < 0.0 {
        let flip = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        r = u * flip * v_t;
    }
    r.iter().all(|v| v.is_finite()).then_some(r)
}

/// Levenberg–Marquardt on the camera with the shape fixed. Parameters: a rotation increment
/// applied on the model side (`R ← R · exp(δ)`, so it turns about the model origin rather
/// than the camera centre), translation, and log focal length.
fn refine_pose(
    start: Pose,
    points: &[Vector3<f64>],
    observed: &[[f64; 2]],
    weights: &[f64],
    focal0: f64,
    fit_focal: bool,
) -> Pose {
    const N: usize = 7;
    let prior = |p: &Pose| if fit_focal { FOCAL_PRIOR_PX2 * (p.focal / focal0).ln().powi(2) } else { 0.0 };
    let total = |p: &Pose| p.cost(points, observed, weights).map(|c| c + prior(p));
    let mut pose = start;
    let Some(mut cost) = total(&pose) else { return pose };
    let mut mu = 1e-3;
    for _ in 0..50 {
        let mut jtj = SMatrix::<f64, N, N>::zeros();
        let mut jtr = SVector::<f64, N>::zeros();
        for ((p, x), &w) in points.iter().zip(observed).zip(weights) {
            let Some(q) = pose.camera_point(p) else { return pose };
            let u = pose.pixel(&q);
            let jp = pose.projection_jacobian(&q);
            // ∂q/∂δ = −R [p]×, ∂q/∂t = I, ∂u/∂log f = f·(x, y)/z.
            let jrot = jp * (-pose.rotation * p.cross_matrix());
            let mut j = SMatrix::<f64, 2, N>::zeros();
            j.fixed_view_mut::<2, 3>(0, 0).copy_from(&jrot);
            j.fixed_view_mut::<2, 3>(0, 3).copy_from(&jp);
            if fit_focal {
                j[(0, 6)] = u[0] - pose.principal[0];
                j[(1, 6)] = u[1] - pose.principal[1];
            }
            let r = nalgebra::Vector2::new(x[0] - u[0], x[1] - u[1]);
            jtj += j.transpose() * j * w;
            jtr += j.transpose() * r * w;
        }
        if fit_focal {
            let lf = (pose.focal / focal0).ln();
            jtj[(6, 6)] += FOCAL_PRIOR_PX2;
            jtr[6] -= FOCAL_PRIOR_PX2 * lf;
        } else {
            jtj[(6, 6)] = 1.0;
        }
        let mut improved = false;
        for _ in 0..12 {
            let mut a = jtj;
            for i in 0..N {
                a[(i, i)] += mu * jtj[(i, i)].max(1e-9);
            }
            let Some(delta) = a.cholesky().map(|ch| ch.solve(&jtr)) else {
                mu *= 4.0;
                continue;
            };
            let rot = Rotation3::from_scaled_axis(Vector3::new(delta[0], delta[1], delta[2]));
            let candidate = Pose {
                rotation: pose.rotation * rot.matrix(),
                translation: pose.translation + Vector3::new(delta[3], delta[4], delta[5]),
                focal: if fit_focal { pose.focal * delta[6].exp() } else { pose.focal },
                principal: pose.principal,
            };
            match total(&candidate) {
                Some(c) if c.is_finite() && c < cost => {
                    let gain = cost - c;
                    pose = candidate;
                    cost = c;
                    mu = (mu / 3.0).max(1e-12);
                    improved = gain > 1e-12 * cost.max(1e-12);
                    break;
                }
                _ => mu *= 4.0,
            }
        }
        if !improved {
            break;
        }
    }
    // Re-orthonormalise against drift of the repeated products.
    if let Some(r) = nearest_rotation(&pose.rotation) {
        pose.rotation = r;
    }
    pose
}

/// Regularised Gauss–Newton for the coefficients with the camera fixed: each pass
/// linearises the projection at the current shape and solves
/// `(Σ w MᵀM + diag(reg)) c = Σ w Mᵀ (r + M c₀)` with `M = ∂π/∂q · R · B_l`.
fn fit_shape(
    lm: &LandmarkModel,
    pose: &Pose,
    start: &DVector<f64>,
    observed: &[[f64; 2]],
    weights: &[f64],
    reg: &DVector<f64>,
) -> Result<DVector<f64>, AgeError> {
    let k = lm.k;
    let mut c = start.clone();
    for _ in 0..3 {
        let mut ata = DMatrix::<f64>::from_diagonal(reg);
        let mut atb = DVector::<f64>::zeros(k);
        let points = lm.points(&c);
        for (l, p) in points.iter().enumerate() {
            let q = pose.camera_point(p).ok_or_else(|| AgeError::Fit(format!("landmark {l} is behind the camera")))?;
            let u = pose.pixel(&q);
            let m: DMatrix<f64> =
                DMatrix::from_column_slice(2, 3, (pose.projection_jacobian(&q) * pose.rotation).as_slice())
                    * &lm.basis[l];
            let r = DVector::from_vec(vec![observed[l][0] - u[0], observed[l][1] - u[1]]);
            let w = weights[l];
            ata += m.transpose() * &m * w;
            atb += m.transpose() * (r + &m * &c) * w;
        }
        let next = ata
            .cholesky()
            .ok_or_else(|| AgeError::Fit("the shape fit is singular; use a regularisation > 0".into()))?
            .solve(&atb);
        let change = (&next - &c).norm();
        c = next;
        if change < 1e-6 {
            break;
        }
    }
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use faceage_formats::model::{LinearModel, ModelMeta, ReferenceMesh};

    struct Rng(u64);
    impl Rng {
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
        fn normal(&mut self) -> f64 {
            let (a, b) = (self.uniform(), self.uniform());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        }
    }

    /// A bumpy 10 cm sphere (Fibonacci vertices) whose 68 landmarks are spread over the
    /// front cap (+z), with `k` random orthonormal shape components scaled so one σ moves
    /// a vertex by about 1 cm RMS.
    fn synthetic(vertex_count: usize, k: usize, seed: u64) -> Model {
        let mut rng = Rng(seed);
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        let mut mean = Vec::with_capacity(3 * vertex_count);
        for i in 0..vertex_count {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / vertex_count as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * i as f64;
            let (x, y) = (r * phi.cos(), r * phi.sin());
            let radius = 10.0 + 0.8 * (3.0 * x).sin() * (2.0 * y).cos() + 0.5 * (4.0 * z).cos();
            mean.extend([x * radius, y * radius, z * radius].map(|v| v as f32));
        }
        let dim = 3 * vertex_count;
        let rows = orthonormal_rows(dim, k, &mut rng);
        let per_vertex = (vertex_count as f32).sqrt();
        let std_dev = (0..k).map(|i| per_vertex * (1.0 - 0.1 * i as f32).max(0.3)).collect();
        // Front cap: the first vertices have the largest z; take 68 spread over them.
        let cap = vertex_count / 5;
        let landmarks = (0..LANDMARK_COUNT).map(|l| (l * cap / LANDMARK_COUNT) as u32).collect();
        Model {
            meta: ModelMeta {
                producer: "fit test".into(),
                source: "synthetic".into(),
                units: "cm".into(),
                scan_count: 0,
                seed: Some(seed),
            },
            mesh: ReferenceMesh {
                vertex_count: vertex_count as u32,
                triangles: vec![],
                uvs: vec![],
                uv_triangles: vec![],
                landmarks,
                regions: vec![],
            },
            shape: LinearModel {
                dim: dim as u32,
                mean,
                components: rows.iter().flatten().map(|&a| a as f32).collect(),
                std_dev,
            },
            expression: None,
            texture: None,
            age: None,
            prt: None,
            details: None,
            detail_contrast: None,
        }
    }

    /// A camera looking at the model turned by `yaw` (about y) and `pitch` (about x).
    fn camera(yaw_deg: f32, pitch_deg: f32, distance: f32, focal: f32) -> Camera {
        let mut cam = Camera::frontal(distance, focal, 800, 800);
        let yaw = Rotation3::from_axis_angle(&Vector3::y_axis(), yaw_deg.to_radians());
        let pitch = Rotation3::from_axis_angle(&Vector3::x_axis(), pitch_deg.to_radians());
        cam.rotation = cam.rotation * yaw.matrix() * pitch.matrix();
        cam.translation += Vector3::new(1.5, -2.0, 0.0);
        cam
    }

    fn observe(model: &Model, cam: &Camera, c: &[f32], noise: f64, rng: &mut Rng) -> Vec<[f32; 2]> {
        let x = crate::model_space::instance(&model.shape, c);
        model
            .mesh
            .landmarks
            .iter()
            .map(|&id| {
                let o = 3 * id as usize;
                let p = cam.project([x[o], x[o + 1], x[o + 2]]);
                [p[0] + (noise * rng.normal()) as f32, p[1] + (noise * rng.normal()) as f32]
            })
            .collect()
    }

    /// The synthetic photos are whole camera frames: the true optical axis goes through
    /// the photo's centre, 1.5 · 800 px is a possible focal length.
    fn whole_frame(options: FitOptions) -> FitOptions {
        FitOptions { framing: Framing::WholeFrame, ..options }
    }

    fn rotation_error_deg(a: &Matrix3<f32>, b: &Matrix3<f32>) -> f32 {
        let d = a.transpose() * b;
        ((d.trace() - 1.0) * 0.5).clamp(-1.0, 1.0).acos().to_degrees()
    }

    #[test]
    fn recovers_a_known_camera_and_shape() {
        let model = synthetic(500, 5, 7);
        let truth_cam = camera(15.0, 5.0, 60.0, 1100.0);
        let truth_c = [1.2f32, -0.8, 0.5, -1.5, 0.9];
        let noise = 0.5;
        // MAP regularisation for this noise level.
        let options = whole_frame(FitOptions { regularisation: (noise * noise) as f32, ..FitOptions::default() });
        let mut mean_square = 0.0;
        let seeds = [99u64, 100, 101, 102];
        for seed in seeds {
            let observed = observe(&model, &truth_cam, &truth_c, noise, &mut Rng(seed));
            let fit = fit_landmarks(&model, &observed, 800, 800, &options).unwrap();
            let rot_err = rotation_error_deg(&fit.camera.rotation, &truth_cam.rotation);
            eprintln!(
                "seed {seed}: rotation error {rot_err:.3}°, focal {:.1} (truth 1100), rms {:.3} px, \
                 {} alternations, c = {:?}",
                fit.camera.focal, fit.rms_px, fit.iterations, fit.shape_coefficients
            );
            assert!(rot_err < 2.0, "rotation off by {rot_err}°");
            assert_eq!(fit.shape_coefficients.len(), 5);
            for (e, t) in fit.shape_coefficients.iter().zip(&truth_c) {
                assert!((e - t).abs() < 0.05, "coefficients {:?} vs {truth_c:?}", fit.shape_coefficients);
            }
            let rel_focal = (fit.camera.focal / truth_cam.focal - 1.0).abs();
            assert!(rel_focal < 0.1, "focal {} vs {}", fit.camera.focal, truth_cam.focal);
            mean_square += (fit.rms_px as f64).powi(2) / seeds.len() as f64;
        }
        // Mean squared 2D residual of per-axis noise σ, less the 12 fitted parameters.
        let expected = noise * noise * 2.0 * (1.0 - 12.0 / 136.0);
        assert!((mean_square - expected).abs() < 0.2 * expected, "mean rms² {mean_square} px², expected ≈ {expected}");
    }

    #[test]
    fn the_fit_does_not_depend_on_the_photos_resolution() {
        // One noisy observation of a face, zoomed so it spreads over more than 160 px,
        // then the same photo at 4 times that resolution (landmarks × 4): in pixels of
        // the tuned scale both are the same problem, so the shape must be the same.
        let model = synthetic(500, 5, 7);
        let truth_c = [1.2f32, -0.8, 0.5, -1.5, 0.9];
        let observed = observe(&model, &camera(15.0, 5.0, 60.0, 1100.0), &truth_c, 1.5, &mut Rng(5));
        let zoomed = |zoom: f32| -> Vec<[f32; 2]> { observed.iter().map(|p| [p[0] * zoom, p[1] * zoom]).collect() };
        let at = |zoom: f32, options: &FitOptions| {
            let size = (800.0 * zoom) as u32;
            fit_landmarks(&model, &zoomed(zoom), size, size, options).unwrap().shape_coefficients
        };
        let options = FitOptions { regularisation: 400.0, iterations: 30, ..FitOptions::default() };
        assert!(pixel_scale(&zoomed(2.0)) > 1.0, "the test face is too small");
        let (two, eight) = (at(2.0, &options), at(8.0, &options));
        let largest = two.iter().zip(&eight).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(largest < 2e-3, "{two:?} vs {eight:?}");
        // The test can tell: counting the 4× photo's errors in its own pixels amounts to
        // a regularisation 16 times weaker, which moves the shape.
        let weaker = at(2.0, &FitOptions { regularisation: 400.0 / 16.0, ..options.clone() });
        let moved = two.iter().zip(&weaker).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        eprintln!("2× vs 8×: largest change {largest:.2e}; 16× weaker prior: {moved:.3}");
        assert!(moved > 20.0 * largest.max(1e-4), "a 16× weaker prior moved the shape only {moved}");
    }

    #[test]
    fn noiseless_fit_is_exact() {
        let model = synthetic(500, 5, 3);
        let truth_cam = camera(-20.0, -8.0, 45.0, 900.0);
        let truth_c = [-0.6f32, 1.1, 0.0, 0.7, -0.3];
        let observed = observe(&model, &truth_cam, &truth_c, 0.0, &mut Rng(1));
        let options = whole_frame(FitOptions { regularisation: 1e-6, iterations: 30, ..FitOptions::default() });
        let fit = fit_landmarks(&model, &observed, 800, 800, &options).unwrap();
        assert!(fit.rms_px < 0.01, "rms {}", fit.rms_px);
        assert!(rotation_error_deg(&fit.camera.rotation, &truth_cam.rotation) < 0.05);
        assert!((fit.camera.focal / 900.0 - 1.0).abs() < 0.01, "focal {}", fit.camera.focal);
        for (e, t) in fit.shape_coefficients.iter().zip(&truth_c) {
            assert!((e - t).abs() < 0.01, "{:?}", fit.shape_coefficients);
        }
    }

    #[test]
    fn fixed_focal_stays_at_the_guess() {
        let model = synthetic(500, 5, 3);
        // The true focal is the guess 1.5 · 800, so the fixed-focal fit is still exact.
        let truth_cam = camera(25.0, 10.0, 50.0, 1200.0);
        let truth_c = [0.4f32, -1.0, 0.8, 0.2, -0.5];
        let observed = observe(&model, &truth_cam, &truth_c, 0.0, &mut Rng(1));
        let options =
            whole_frame(FitOptions { fit_focal: false, regularisation: 1e-6, iterations: 30, ..FitOptions::default() });
        let fit = fit_landmarks(&model, &observed, 800, 800, &options).unwrap();
        assert_eq!(fit.camera.focal, 1200.0);
        assert!(fit.rms_px < 0.01, "rms {}", fit.rms_px);
        assert!(rotation_error_deg(&fit.camera.rotation, &truth_cam.rotation) < 0.05);
        assert!((fit.camera.translation - truth_cam.translation).norm() < 0.05);
    }

    #[test]
    fn a_crop_is_fitted_as_the_face_moves() {
        // The same noisy face in an 800² photo and padded into a 1300×1000 canvas at
        // (310, 120): as a crop, the fit moves with the face (principal point included) and
        // is otherwise the same; as a whole frame, the padding changes the perspective.
        let model = synthetic(500, 5, 7);
        let observed =
            observe(&model, &camera(15.0, 5.0, 60.0, 1100.0), &[1.2, -0.8, 0.5, -1.5, 0.9], 0.5, &mut Rng(7));
        let padded: Vec<[f32; 2]> = observed.iter().map(|p| [p[0] + 310.0, p[1] + 120.0]).collect();
        let fits = |framing: Framing| {
            let options = FitOptions { framing, ..FitOptions::default() };
            (
                fit_landmarks(&model, &observed, 800, 800, &options).unwrap(),
                fit_landmarks(&model, &padded, 1300, 1000, &options).unwrap(),
            )
        };
        let difference = |a: &LandmarkFit, b: &LandmarkFit| {
            let c =
                a.shape_coefficients.iter().zip(&b.shape_coefficients).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
            let focal = (a.camera.focal / b.camera.focal - 1.0).abs();
            (c, focal, rotation_error_deg(&a.camera.rotation, &b.camera.rotation))
        };
        let (alone, in_canvas) = fits(Framing::Crop);
        let (c, focal, turn) = difference(&alone, &in_canvas);
        assert!(c < 1e-3 && focal < 1e-4 && turn < 0.01, "crop: coefficients {c}, focal {focal}, rotation {turn}°");
        assert!((in_canvas.camera.translation - alone.camera.translation).norm() < 1e-3);
        for a in 0..2 {
            let moved = in_canvas.camera.principal[a] - alone.camera.principal[a];
            assert!((moved - [310.0, 120.0][a]).abs() < 1e-2, "principal point moved by {moved}");
        }
        let (alone, in_canvas) = fits(Framing::WholeFrame);
        let (c, focal, turn) = difference(&alone, &in_canvas);
        eprintln!("whole frame: coefficients {c:.3}, focal {focal:.3}, rotation {turn:.2}°");
        assert!(c > 0.01 || turn > 0.1, "the padding should change a whole frame's fit");
    }

    /// `k` orthonormal random rows of length `dim` (Gram–Schmidt on normal draws).
    fn orthonormal_rows(dim: usize, k: usize, rng: &mut Rng) -> Vec<Vec<f64>> {
        let mut rows: Vec<Vec<f64>> = Vec::new();
        for _ in 0..k {
            let mut v: Vec<f64> = (0..dim).map(|_| rng.normal()).collect();
            for r in &rows {
                let d: f64 = v.iter().zip(r).map(|(a, b)| a * b).sum();
                v.iter_mut().zip(r).for_each(|(a, b)| *a -= d * b);
            }
            let n = v.iter().map(|a| a * a).sum::<f64>().sqrt();
            v.iter_mut().for_each(|a| *a /= n);
            rows.push(v);
        }
        rows
    }

    /// `synthetic` plus `ke` expression components, orthonormal to each other (not to the
    /// shape ones: real expression modes are not either), one σ ≈ 0.5 cm RMS per vertex.
    fn with_expression(mut model: Model, ke: usize, seed: u64) -> Model {
        let mut rng = Rng(seed);
        let dim = model.shape.dim as usize;
        let rows = orthonormal_rows(dim, ke, &mut rng);
        let per_vertex = 0.5 * ((dim / 3) as f32).sqrt();
        model.expression = Some(LinearModel {
            dim: dim as u32,
            mean: vec![0.0; dim],
            components: rows.iter().flatten().map(|&a| a as f32).collect(),
            std_dev: vec![per_vertex; ke],
        });
        model
    }

    #[test]
    fn recovers_a_known_expression_and_improves_the_shape() {
        let model = with_expression(synthetic(500, 5, 7), 4, 21);
        let truth_cam = camera(-10.0, 4.0, 55.0, 1000.0);
        let (truth_c, truth_e) = ([0.9f32, -0.7, 0.4, 1.1, -0.5], [1.5f32, -1.0, 0.8, 0.0]);
        let observe_expr = |noise: f64, seed: u64| -> Vec<[f32; 2]> {
            let x = crate::model_space::fitted_positions(&model, &truth_c, &truth_e);
            let mut rng = Rng(seed);
            model
                .mesh
                .landmarks
                .iter()
                .map(|&id| {
                    let p = truth_cam.project(x[id as usize]);
                    [p[0] + (noise * rng.normal()) as f32, p[1] + (noise * rng.normal()) as f32]
                })
                .collect()
        };
        let noise = 0.5;
        let joint = FitOptions {
            regularisation: (noise * noise) as f32,
            expression_regularisation: (noise * noise) as f32,
            iterations: 20,
            ..FitOptions::default()
        };
        let shape_only = FitOptions { expression_components: 0, ..joint.clone() };
        let shape_error = |c: &[f32]| -> f32 {
            let (a, b) =
                (crate::model_space::instance(&model.shape, c), crate::model_space::instance(&model.shape, &truth_c));
            (a.iter().zip(&b).map(|(x, y)| (x - y).powi(2)).sum::<f32>() / (a.len() / 3) as f32).sqrt()
        };
        for seed in [5u64, 6, 7] {
            let observed = observe_expr(noise, seed);
            let fit = fit_landmarks(&model, &observed, 800, 800, &joint).unwrap();
            let plain = fit_landmarks(&model, &observed, 800, 800, &shape_only).unwrap();
            let (e_joint, e_plain) = (shape_error(&fit.shape_coefficients), shape_error(&plain.shape_coefficients));
            eprintln!(
                "seed {seed}: expression {:?} (truth {truth_e:?}); shape RMS error joint {e_joint:.3} cm, \
                 shape only {e_plain:.3} cm; rms {:.3} vs {:.3} px",
                fit.expression_coefficients, fit.rms_px, plain.rms_px
            );
            assert_eq!(fit.expression_coefficients.len(), 4);
            assert!(plain.expression_coefficients.is_empty());
            for (e, t) in fit.expression_coefficients.iter().zip(&truth_e) {
                assert!((e - t).abs() < 0.1, "expression {:?} vs {truth_e:?}", fit.expression_coefficients);
            }
            assert!(e_joint < 0.5 * e_plain, "shape error joint {e_joint} vs shape only {e_plain}");
            // Per-axis noise σ = 0.5 px gives ≈ 0.7 px RMS distance at the truth.
            assert!(fit.rms_px < 1.0 && plain.rms_px > 2.0, "rms {} vs {}", fit.rms_px, plain.rms_px);
        }
    }

    #[test]
    fn rejects_bad_input() {
        let mut model = synthetic(300, 2, 5);
        let observed = observe(&model, &camera(0.0, 0.0, 50.0, 1000.0), &[], 0.0, &mut Rng(2));
        let opts = FitOptions::default();
        assert!(fit_landmarks(&model, &observed[..67], 800, 800, &opts).is_err());
        let mut bad = observed.clone();
        bad[30][1] = f32::NAN;
        assert!(fit_landmarks(&model, &bad, 800, 800, &opts).is_err());
        assert!(fit_landmarks(&model, &observed, 800, 800, &opts).is_ok());
        model.mesh.landmarks[5] = 300;
        let err = fit_landmarks(&model, &observed, 800, 800, &opts).unwrap_err();
        assert!(err.to_string().contains("landmark 5"), "{err}");
    }

    #[test]
    fn fit_time_for_a_25k_vertex_model() {
        let model = synthetic(25_000, 20, 11);
        let truth_cam = camera(10.0, -5.0, 55.0, 1000.0);
        let truth_c: Vec<f32> = (0..20).map(|i| ((i * 7 % 5) as f32 - 2.0) * 0.4).collect();
        let observed = observe(&model, &truth_cam, &truth_c, 0.5, &mut Rng(4));
        let start = std::time::Instant::now();
        let fit = fit_landmarks(&model, &observed, 800, 800, &whole_frame(FitOptions::default())).unwrap();
        let elapsed = start.elapsed();
        eprintln!(
            "25k-vertex, 20-component fit: {:.1} ms, {} alternations, rms {:.3} px",
            elapsed.as_secs_f64() * 1e3,
            fit.iterations,
            fit.rms_px
        );
        assert!(rotation_error_deg(&fit.camera.rotation, &truth_cam.rotation) < 2.0);
        assert!(fit.rms_px < 1.0);
    }
}
