//! wbwam-engine: the numeric engine under the models. It knows nothing of motion.
//!
//! Everything is fp32, row-major, in flat `&[f32]` slices whose shapes are given in comments and
//! arguments. Each layer has an explicit forward and backward (in the spirit of llm.c); `gemm`
//! does the matrix products; elementwise chains are fused and parallel over rows with rayon;
//! parameters and their gradients live in one flat [`params::ParamStore`]. The layout (flat
//! buffers, explicit calls) is what a CUDA backend would mirror with device buffers.

pub mod act;
pub mod attention;
pub mod bf16;
pub mod linear;
pub mod matmul;
pub mod norm;
pub mod optim;
pub mod parallel;
pub mod params;
pub mod rope;
pub mod simd;
