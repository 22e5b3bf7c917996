//! One Motion Expert bench of the reference protocol at a time, for profiling (`wbwam bench
//! --only engine` runs all four): `cargo bench -p wbwam-models --bench motion_expert -- BENCH
//! [THREADS]`, BENCH one of `small`, `train` (`reference-train`), `infer` (`reference-infer`),
//! `paper`. Levels as `wbwam bench`: `WBWAM_SIMD`, and the `avx512` feature of wbwam-engine.

use wbwam_models::bench::{bench_sample, bench_train};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // cargo passes `--bench` to harness-free benches; the bench name is the first other word.
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let which = args.first().map_or("infer", String::as_str);
    let threads = args.get(1).map_or(Ok(2), |t| t.parse::<usize>())?;
    let s = wbwam_engine::simd::level();
    println!("{}, {threads} threads, our kernels {s}, gemm {}", wbwam_engine::simd::cpu_model(), wbwam_engine::simd::gemm_level());
    let line = match which {
        "small" => bench_train("small", threads, 64, 3, 20)?.summary(),
        "train" => bench_train("reference-train", threads, 64, 3, 20)?.summary(),
        "infer" => bench_sample("reference-infer", threads, 1, 4, 2, 10)?.summary(),
        "paper" => bench_sample("paper", threads, 1, 4, 2, 10)?.summary(),
        other => return Err(format!("unknown bench {other:?}: small, train, infer or paper").into()),
    };
    println!("{line}");
    Ok(())
}
