//! The small-product kernels on the models' shapes, one thread: GFLOP/s at the level of
//! `WBWAM_SIMD` (run it once per level to compare them; `scalar` is `gemm`'s path).
//!
//! `cargo bench -p wbwam-engine --bench kernels` (and `WBWAM_SIMD=scalar cargo bench ...`).
//! Where the CPU has AVX-512 BF16 the products with the weight from memory run again with a
//! bf16 weight (`matmul_nt_bf16`).

use std::time::Instant;
use wbwam_engine::bf16::{self, Bf16Matrix};
use wbwam_engine::matmul::{matmul_nn_strided, matmul_nt, matmul_nt_bf16, matmul_nt_strided, Layout, Strides};
use wbwam_engine::simd;

/// Median seconds per call of `f` over calls filling about 0.3 s, after one warm-up call.
fn time(mut f: impl FnMut()) -> f64 {
    f();
    let start = Instant::now();
    f();
    let once = start.elapsed().as_secs_f64().max(1e-7);
    let reps = ((0.3 / once) as usize).clamp(5, 10_000);
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[reps / 2]
}

fn main() {
    let level = simd::requested_level().unwrap_or_else(|e| panic!("{e}"));
    println!("{}: our kernels {} (WBWAM_SIMD={}), gemm {}; one thread", simd::cpu_model(), simd::level(), level.map_or("unset", |l| l.name()), simd::gemm_level());
    let fill = |n: usize| (0..n).map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.01).collect::<Vec<f32>>();
    // x W^T: tokens x in -> out, as the Linear layers of the presets run them at sampling time
    // (48 motion tokens at batch 1, 16 text tokens).
    for (m, k, n, what) in [
        (48, 512, 1536, "infer qkv"),
        (48, 512, 2048, "infer ffn up"),
        (48, 2048, 512, "infer ffn down"),
        (16, 384, 512, "text -> kv"),
        (48, 512, 3072, "paper q/k/v"),
        (48, 3072, 512, "paper o"),
    ] {
        let (a, b, bias) = (fill(m * k), fill(n * k), fill(n));
        let mut c = vec![0.0f32; m * n];
        let s = time(|| matmul_nt(m, k, n, &a, &b, Some(&bias), &mut c, false, 1));
        println!("  x W^T + b {m:>3} x {k:>4} x {n:>4} ({what:<14}) {:>7.1} GFLOP/s  {:>8.1} us", 2.0 * (m * k * n) as f64 / s / 1e9, s * 1e6);
    }
    // The same products with the weight from memory, as in sampling (a model's weights are
    // far larger than L3): one call on each of 32 weights in turn, 64 MiB to 200 MiB in all.
    for (m, k, n, what) in [(48, 512, 1536, "infer qkv"), (48, 2048, 512, "infer ffn down"), (48, 512, 3072, "paper q/k/v")] {
        let (a, bias) = (fill(m * k), fill(n));
        let weights: Vec<Vec<f32>> = (0..32).map(|i| fill(n * k + i)[i..].to_vec()).collect();
        let mut c = vec![0.0f32; m * n];
        let mut next = 0;
        let s = time(|| {
            matmul_nt(m, k, n, &a, &weights[next], Some(&bias), &mut c, false, 1);
            next = (next + 1) % weights.len();
        });
        println!("  x W^T + b {m:>3} x {k:>4} x {n:>4} ({what:<14}) {:>7.1} GFLOP/s  {:>8.1} us  W from memory", 2.0 * (m * k * n) as f64 / s / 1e9, s * 1e6);
        match bf16::available() {
            Ok(()) => {
                let weights: Vec<Bf16Matrix> = weights.iter().map(|w| Bf16Matrix::from_f32(&w[..n * k], n, k)).collect();
                let s = time(|| {
                    matmul_nt_bf16(m, k, n, &a, &weights[next], Some(&bias), &mut c, false, 1);
                    next = (next + 1) % weights.len();
                });
                println!("  x W^T + b {m:>3} x {k:>4} x {n:>4} ({what:<14}) {:>7.1} GFLOP/s  {:>8.1} us  W from memory, bf16", 2.0 * (m * k * n) as f64 / s / 1e9, s * 1e6);
            }
            Err(e) => println!("  (bf16 rows not run: {e})"),
        }
    }
    // One attention head inside a 4-head buffer: scores q k^T and the output P V.
    for (tq, tk, hd) in [(48, 48, 32), (48, 48, 64), (48, 16, 128)] {
        let inner = 4 * hd;
        let (q, kv, p) = (fill(tq * inner), fill(tk * inner), fill(tq * tk));
        let mut s_buf = vec![0.0f32; tq * tk];
        let mut o = vec![0.0f32; tq * inner];
        // SAFETY: every view lies inside the buffers above (rows of `inner`, head 0).
        let qk = time(|| unsafe { matmul_nt_strided(tq, hd, tk, q.as_ptr(), inner, kv.as_ptr(), inner, s_buf.as_mut_ptr(), tk, false) });
        let pv = time(|| unsafe { matmul_nn_strided(tq, tk, hd, p.as_ptr(), Strides::of(Layout::Plain, tk), kv.as_ptr(), inner, o.as_mut_ptr(), inner, false) });
        let flops = 2.0 * (tq * tk * hd) as f64;
        println!("  head {tq} x {tk}, dim {hd:>3}: q k^T {:>6.1} GFLOP/s, P V {:>6.1} GFLOP/s", flops / qk / 1e9, flops / pv / 1e9);
    }
}
