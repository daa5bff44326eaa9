//! The hand-written CPU kernels under the networks, apart from the networks themselves:
//! the fused hidden units and their derivatives ([`units`]), the layer products and
//! their weight gradients ([`matmul`]), the recurrent layer's weight gradient over its
//! live samples ([`recurrent_weight_gradient`]), the one door to gemm they share
//! ([`gemm`]), and the one gate every SIMD path enters through ([`simd`]). Each is a Burn
//! operation (or its loop) on flex with a portable path beside its SIMD ones, tested
//! against it. The recurrent layer's loop through time uses them from
//! [`super::recurrent`].

pub mod gemm;
pub mod matmul;
pub mod recurrent_weight_gradient;
pub mod simd;
pub mod units;
