//! faceage runtime: load a model and age or rejuvenate the face in a portrait photo.

pub mod render;
