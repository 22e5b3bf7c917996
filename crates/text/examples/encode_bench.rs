//! Encode throughput of all-MiniLM-L6-v2: 256 short motion descriptions, in rayon pools of one and
//! two threads; one warm-up, then the median of five runs.
//!
//! `cargo run --release -p wbwam-text --example encode_bench [MODEL_DIR]`

use std::time::Instant;
use wbwam_text::{default_cache_root, fetch_minilm, BertEncoder, TextEncoder};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = match std::env::args_os().nth(1) {
        Some(d) => d.into(),
        None => fetch_minilm(&default_cache_root())?,
    };
    let enc = BertEncoder::load(&dir)?;
    let who = ["a person", "a man", "a woman", "someone"];
    let what = [
        "walks forward",
        "waves with the right hand",
        "squats down slowly",
        "reaches up",
        "turns around",
        "jumps in place",
        "kicks with the left leg",
        "sits down",
    ];
    let how = [
        "",
        " and stops",
        " twice",
        " then walks back",
        " quickly",
        " carefully",
        " while looking left",
        " in a circle",
    ];
    let texts: Vec<String> =
        (0..256).map(|i| format!("{} {}{}", who[i % 4], what[(i / 4) % 8], how[(i / 32) % 8])).collect();
    let refs: Vec<&str> = texts.iter().map(String::as_str).collect();
    let tokens: usize = refs.iter().map(|t| enc.tokenize(t).map(|x| x.0.len()).unwrap_or(0)).sum();
    println!("{} sentences, {:.1} tokens each on average", refs.len(), tokens as f64 / refs.len() as f64);
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
        let mut times = pool.install(|| -> Result<Vec<f64>, wbwam_text::TextError> {
            enc.encode(&refs)?;
            (0..5)
                .map(|_| {
                    let t = Instant::now();
                    enc.encode(&refs).map(|_| t.elapsed().as_secs_f64())
                })
                .collect()
        })?;
        times.sort_by(f64::total_cmp);
        let med = times[2];
        println!("{threads} thread(s): {:.1} ms per batch, {:.0} sentences/s", med * 1e3, refs.len() as f64 / med);
    }
    Ok(())
}
