//! Runs the engine benchmarks on the reference protocol and prints one line per bench (and one
//! JSON line each with `--json`).
//!
//! ```text
//! cargo run --release -p wbwam-models --features wbwam-engine/avx512 --example bench_engine -- [--json] [--threads N] [--reps N] [BENCH...]
//! ```
//! (without `--features wbwam-engine/avx512` the engine runs AVX2 at most; `WBWAM_SIMD` caps our kernels).
//! BENCH is any of `train-small`, `train-reference`, `infer`, `paper`, `infer-bf16`, `paper-bf16`
//! (default: the first four; the bf16 ones need AVX-512 BF16).
//! `--reps N` replaces the protocol's 20 timed steps / 10 timed samples (for profiling).

fn main() {
    let mut json = false;
    let mut threads = std::thread::available_parallelism().map_or(2, |n| n.get());
    let mut reps: Option<usize> = None;
    let mut which = vec![];
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--json" => json = true,
            "--threads" => threads = args.next().and_then(|v| v.parse().ok()).expect("--threads N"),
            "--reps" => reps = Some(args.next().and_then(|v| v.parse().ok()).expect("--reps N")),
            _ => which.push(a),
        }
    }
    if which.is_empty() {
        which = ["train-small", "train-reference", "infer", "paper"].map(String::from).to_vec();
    }
    use wbwam_models::bench::{bench_sample, bench_train, Precision};
    println!("# {}, {threads} threads; levels: {}", wbwam_engine::simd::cpu_model(), wbwam_engine::simd::levels());
    for w in which {
        let (line, value) = match w.as_str() {
            "train-small" => bench_train("small", threads, 64, 3, reps.unwrap_or(20)).map(|r| (r.summary(), serde_json::to_string(&r))),
            "train-reference" => bench_train("reference-train", threads, 64, 3, reps.unwrap_or(20)).map(|r| (r.summary(), serde_json::to_string(&r))),
            "infer" | "infer-bf16" | "paper" | "paper-bf16" => {
                let name = if w.starts_with("infer") { "reference-infer" } else { "paper" };
                let precision = if w.ends_with("bf16") { Precision::Bf16 } else { Precision::F32 };
                bench_sample(name, precision, threads, 1, 4, 2, reps.unwrap_or(10)).map(|r| (r.summary(), serde_json::to_string(&r)))
            }
            other => panic!("unknown bench {other} (train-small, train-reference, infer, paper, infer-bf16, paper-bf16)"),
        }
        .unwrap_or_else(|e| panic!("{e}"));
        println!("# {line}");
        if json {
            println!("{}", value.expect("bench results serialize"));
        }
    }
}
