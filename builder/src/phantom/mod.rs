//! The phantom population: the built-in default data, a synthetic scan folder whose
//! ageing is known exactly, so that every stage of faceage can be checked against it.

pub mod fields;
pub mod head;
pub mod identity;
pub mod occlusion;
pub mod population;
pub mod portrait;
pub mod shape_ageing;
pub mod skin;
pub mod spots;
pub mod texels;
pub mod wrinkles;

pub use population::{run, PhantomArgs};
