//! Skin detail in UV texture space (thesis ch. 5–7): what a Morphable Model averages
//! away. Detail transfer from a donor (Laplacian pyramid blending), wrinkle growth along
//! the model's propagation maps, pigment-spot synthesis and removal. Every function here
//! works on the model's UV texture; `crate::ageing` carries the change into the photo.

pub mod contrast;
pub mod fill;
pub mod pyramid;
pub mod receiver;
pub mod skin;
pub mod spots;
pub mod transfer;
pub mod wrinkle_growth;
