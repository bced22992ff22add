//! The light of the photo and what the model's shading needs of the fit: the model's mean
//! albedo at a pixel, the light estimated on the face's pixels (local, and shadow-aware
//! with MoMo-PRT, eq 4.8–4.9), and the MoMo-PRT transfer at any shape coefficients.

use faceage_formats::image::LinearImage;
use faceage_formats::model::Model;

use crate::fit_photo::{lattice_pixels, sampled_pixels, sampled_triangles};
use crate::model_space::fitted_positions;
use crate::prt::{estimate_light_prt, local_transfer, transfer_with_expression, Transfer};
use crate::render::{vertex_normals, Raster, ShLight, NO_TRIANGLE};
use crate::shading::estimate_light;
use crate::AgeError;

/// The mean albedo at raster pixel `i` (1 without a texture model or off its UV map).
pub(super) fn albedo_at(model: &Model, mean_albedo: Option<&LinearImage>, raster: &Raster, i: usize) -> [f32; 3] {
    match (mean_albedo, uv_at(model, raster, i)) {
        (Some(t), Some(uv)) => t.sample_bilinear(uv[0] * t.width as f32, uv[1] * t.height as f32),
        _ => [1.0; 3],
    }
}

/// Texture coordinates of the surface seen at pixel `i`.
pub(super) fn uv_at(model: &Model, raster: &Raster, i: usize) -> Option<[f32; 2]> {
    let t = raster.triangle[i];
    if t == NO_TRIANGLE {
        return None;
    }
    let corners = model.mesh.uv_triangles.get(t as usize)?;
    let w = raster.bary[i];
    let mut uv = [0.0f32; 2];
    for (c, wc) in corners.iter().zip(w) {
        let p = model.mesh.uvs.get(*c as usize)?;
        uv[0] += wc * p[0];
        uv[1] += wc * p[1];
    }
    Some(uv)
}

/// Estimates the light from the face pixels, with the model's mean albedo when it has
/// a texture model (otherwise albedo 1: the light then carries the skin colour, which
/// is all the shading ratio needs): the local light, and with `transfer` (MoMo-PRT at the
/// fitted shape) the shadow-aware one (eq 4.8–4.9; else the local one again). Both take
/// the same pixels.
pub(super) fn fit_lights(
    model: &Model,
    photo: &LinearImage,
    raster: &Raster,
    normals: &[[f32; 3]],
    transfer: Option<&[Transfer]>,
    mean_albedo: Option<&LinearImage>,
) -> Result<(ShLight, ShLight), AgeError> {
    let triangles = &model.mesh.triangles;
    // The pixels of the region the model ages, as the fits sample them (not the neck, the
    // ears or the back of the head, which hair or a collar cover and a crop cuts); about
    // 20k are plenty for 27 unknowns.
    let picked = lattice_pixels(raster, &sampled_pixels(raster, &sampled_triangles(model)), 20_000);
    let albedo_at = |i: usize| albedo_at(model, mean_albedo, raster, i);
    let observed = |i: usize| photo.pixels[raster.image_index(i, photo.width)];
    let enough = |count: usize| {
        (count >= 27).then_some(()).ok_or_else(|| {
            AgeError::Fit(format!(
                "the fitted face covers only {count} pixels of the photo; too few to estimate the light"
            ))
        })
    };
    let mut samples = Vec::with_capacity(picked.len());
    for &i in &picked {
        let Some(n) = raster.interpolate(i, triangles, normals) else { continue };
        samples.push((unit_or_facing(n), albedo_at(i), observed(i)));
    }
    enough(samples.len())?;
    let local = estimate_light(&samples, 1e-3)?;
    let Some(transfer) = transfer else { return Ok((local, local)) };
    let samples: Vec<(Transfer, [f32; 3], [f32; 3])> = picked
        .iter()
        .filter_map(|&i| Some((raster.interpolate(i, triangles, transfer)?, albedo_at(i), observed(i))))
        .collect();
    enough(samples.len())?;
    Ok((local, estimate_light_prt(&samples, 1e-3)?))
}

/// The transfer at shape coefficients θ and expression β (None without PRT): MoMo-PRT for
/// the coefficients its maps take, plus the unshadowed (local) transfer change of the rest,
/// `W_i [1, θ_≤k, β_≤m] + T_local(θ, β) − T_local(θ_≤k, β_≤m)`. The maps are fitted on the
/// leading components only (the bake's hypercube), while the fit and the age direction move
/// all of them: without the local part their change of the surface would not shade at all
/// (on FG-NET, PRT shading then aged faces less than local shading did). Dark vertices keep
/// zero transfer. `normals` are the vertex normals of the whole shape (θ, β), which the
/// caller has already. A section that does not match the mesh is an error.
pub(super) fn prt_transfer_at(
    model: &Model,
    coefficients: &[f32],
    expression: &[f32],
    normals: &[[f32; 3]],
) -> Result<Option<Vec<Transfer>>, AgeError> {
    let Some(prt) = &model.prt else { return Ok(None) };
    if prt.vertex_count != model.mesh.vertex_count {
        return Err(AgeError::Invalid(format!(
            "the PRT section has {} vertices, the mesh {}",
            prt.vertex_count, model.mesh.vertex_count
        )));
    }
    let mut transfer = transfer_with_expression(prt, coefficients, expression)?;
    let (ks, ke) = (prt.shape_components as usize, prt.expression_components as usize);
    if coefficients.len() > ks || expression.len() > ke {
        if normals.len() != transfer.len() {
            return Err(AgeError::Invalid(format!(
                "PRT transfer: {} vertex normals for {} vertices",
                normals.len(),
                transfer.len()
            )));
        }
        let all = local_transfer(normals);
        let mapped_shape = &coefficients[..ks.min(coefficients.len())];
        let mapped_expression = &expression[..ke.min(expression.len())];
        let mapped = local_transfer(&vertex_normals(
            &fitted_positions(model, mapped_shape, mapped_expression),
            &model.mesh.triangles,
        ));
        let mut dark = prt.dark.iter().peekable();
        for (v, ((t, a), m)) in transfer.iter_mut().zip(&all).zip(&mapped).enumerate() {
            if dark.next_if(|&&d| d as usize == v).is_some() {
                continue;
            }
            for j in 0..t.len() {
                t[j] += a[j] - m[j];
            }
        }
    }
    Ok(Some(transfer))
}

/// `v` normalised; facing the camera (+z) when it is zero.
pub(super) fn unit_or_facing(v: [f32; 3]) -> [f32; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n > 0.0 {
        [v[0] / n, v[1] / n, v[2] / n]
    } else {
        [0.0, 0.0, 1.0]
    }
}
