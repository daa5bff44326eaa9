//! `bench products`: the layer products of one evaluation of Φ, each timed alone on one
//! thread, as Φ runs them on one chunk of rows: the forward pass `x W`, the input
//! gradient `g Wᵀ` and the weight gradient `xᵀ g`, through [`crate::policy::matmul`]
//! (the same calls, strides and result buffers as training: gemm, and the weight
//! gradients' own kernel).
//!
//! It says how close the products are to the core's arithmetic limit: divide each
//! figure's GFLOP/s by the core's peak (two FMA units: 32 f32 flops per cycle with
//! AVX2, 64 with AVX-512). The recurrent layer's per-step products are in `bench gps`.

use std::time::Instant;

use anyhow::{Result, ensure};
use burn::tensor::{DType, Device, Tensor, TensorData};

use crate::biped::ACTION_DIM;
use crate::policy::Architecture;
use crate::policy::matmul::matmul;
use crate::task::FEATURE_DIM;

/// One product `[m, k] × [k, n]` and which operand is a transposed view.
struct Product {
    name: String,
    m: usize,
    k: usize,
    n: usize,
    lhs_transposed: bool,
    rhs_transposed: bool,
}

pub fn products(arch: &str, rows: usize, repeats: usize) -> Result<()> {
    ensure!(
        rows > 0 && repeats > 0,
        "--rows and --repeats must be positive"
    );
    let config = crate::policy::PolicyConfig::preset(arch)?;
    ensure!(
        config.architecture != Architecture::Recurrent,
        "`bench products` times feed-forward layers; the recurrent layer's per-step products are in `bench gps --arch {arch}`"
    );
    let h = config.hidden;
    let hidden_layers = if config.architecture == Architecture::Deep {
        2
    } else {
        1
    };
    let mut widths = vec![FEATURE_DIM];
    widths.extend(std::iter::repeat_n(h, hidden_layers));
    widths.push(ACTION_DIM);
    let mut list = Vec::new();
    for (l, w) in widths.windows(2).enumerate() {
        let (i, o) = (w[0], w[1]);
        let layer = l + 1;
        list.push(Product {
            name: format!("forward {layer}: x W"),
            m: rows,
            k: i,
            n: o,
            lhs_transposed: false,
            rhs_transposed: false,
        });
        if l > 0 {
            list.push(Product {
                name: format!("input gradient {layer}: g Wᵀ"),
                m: rows,
                k: o,
                n: i,
                lhs_transposed: false,
                rhs_transposed: true,
            });
        }
        list.push(Product {
            name: format!("weight gradient {layer}: xᵀ g"),
            m: i,
            k: rows,
            n: o,
            lhs_transposed: true,
            rhs_transposed: false,
        });
    }
    let device = Device::flex();
    let mut figures = Vec::new();
    let mut total = 0.0;
    for p in &list {
        let seconds = time_product(p, repeats, &device);
        let gflops = 2.0 * (p.m * p.k * p.n) as f64 / seconds / 1e9;
        total += seconds;
        println!(
            "{:<28} [{}, {}] × [{}, {}]  {:8.3} ms  {gflops:6.1} GFLOP/s",
            p.name,
            p.m,
            p.k,
            p.k,
            p.n,
            seconds * 1e3
        );
        figures.push(serde_json::json!({
            "product": p.name, "m": p.m, "k": p.k, "n": p.n,
            "seconds": seconds, "gflops": gflops,
        }));
    }
    println!(
        "{arch}: one chunk's products ({rows} rows) in {:.2} ms on one thread",
        total * 1e3
    );
    println!(
        "{}",
        serde_json::json!({
            "bench": "products",
            "arch": arch,
            "rows": rows,
            "seconds_per_chunk": total,
            "products": figures,
        })
    );
    Ok(())
}

/// The minimum over `repeats` of one product's time, after a warm-up, on this thread.
fn time_product(p: &Product, repeats: usize, device: &Device) -> f64 {
    // Stored as training stores them: a transposed operand is a view of a row-major
    // matrix (the activations `x` `[rows, in]`, the weights `W` `[in, out]`).
    let operand = |rows: usize, cols: usize, seed: usize, transposed: bool| {
        let (r, c) = if transposed {
            (cols, rows)
        } else {
            (rows, cols)
        };
        let v: Vec<f32> = (0..r * c)
            .map(|i| ((i * 2_654_435_761 + seed) % 1000) as f32 / 500.0 - 1.0)
            .collect();
        let t = Tensor::<2>::from_data(TensorData::new(v, [r, c]), (device, DType::F32));
        if transposed { t.transpose() } else { t }
    };
    let lhs = operand(p.m, p.k, 1, p.lhs_transposed);
    let rhs = operand(p.k, p.n, 2, p.rhs_transposed);
    let run = || {
        rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("a one-thread pool")
            .install(|| {
                let start = Instant::now();
                let out = matmul(lhs.clone(), rhs.clone());
                let seconds = start.elapsed().as_secs_f64();
                drop(out);
                seconds
            })
    };
    run();
    (0..repeats).map(|_| run()).fold(f64::INFINITY, f64::min)
}
