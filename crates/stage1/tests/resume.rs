//! Training on a small synthetic corpus: an interrupted and resumed run takes exactly the steps
//! of an uninterrupted one; the loss falls; the checkpoint evaluates.

use std::path::Path;

use wbwam_corpus::build::build;
use wbwam_corpus::config::{CorpusConfig, Filters, SourceConfig};
use wbwam_corpus::store::Corpus;
use wbwam_stage1::checkpoint;
use wbwam_stage1::config::Stage1Config;
use wbwam_stage1::eval::{evaluate, EvalOptions};
use wbwam_stage1::train::Trainer;
use wbwam_train::Trainer as _;
use wbwam_text::{TextEmbedding, TextEncoder, TextError};

/// A deterministic stand-in encoder: token `i` of a text is a hash-seeded vector, so different
/// texts differ and the cache round trip is exercised without fetching a model.
struct HashEncoder;

impl TextEncoder for HashEncoder {
    fn name(&self) -> &str {
        "hash-test"
    }

    fn dim(&self) -> usize {
        8
    }

    fn encode(&self, texts: &[&str]) -> Result<Vec<TextEmbedding>, TextError> {
        Ok(texts
            .iter()
            .map(|t| {
                let words: Vec<&str> = std::iter::once("[CLS]").chain(t.split_whitespace()).chain(std::iter::once("[SEP]")).take(32).collect();
                let mut tokens = vec![];
                for w in &words {
                    let h = w.bytes().fold(1469598103934665603u64, |h, b| (h ^ b as u64).wrapping_mul(1099511628211));
                    tokens.extend((0..8).map(|k| (((h >> (k * 8)) & 0xff) as f32 / 128.0) - 1.0));
                }
                TextEmbedding { tokens, len: words.len() }
            })
            .collect())
    }
}

fn corpus(dir: &Path) -> Corpus {
    let bvh = dir.join("bvh");
    let files = wbwam_motion::synthetic::write_dataset(&bvh, 3, 3, 4.0, 30.0).unwrap();
    let cfg = CorpusConfig {
        root: None,
        filters: Filters::default(),
        sources: vec![SourceConfig::synthetic(files.iter().map(|p| p.to_string_lossy().into_owned()).collect(), Some(bvh.join("texts.tsv")))],
    };
    let out = dir.join("corpus");
    build(&cfg, Path::new("<test>"), &out, None, &|_, _| {}).unwrap();
    wbwam_text::embed_corpus(&out, &HashEncoder, &mut |_, _| {}).unwrap();
    Corpus::open(&out).unwrap()
}

fn config(corpus: &Path, out: &Path, steps: u64) -> Stage1Config {
    let text = format!(
        "[model]\npreset = \"tiny\"\ndim = 32\nheads = 2\nhead_dim = 16\nffn_dim = 64\ntext_dim = 8\n[data]\ncorpus = {:?}\nencoder = \"hash-test\"\n[train]\nsteps = {steps}\nbatch = 6\nlr = 2e-3\neval_every = 0\ncheckpoint_every = 0\nout = {:?}\n",
        corpus.to_string_lossy(),
        out.to_string_lossy()
    );
    Stage1Config::parse(&text, Path::new("test.toml")).unwrap()
}

#[test]
fn resumed_run_equals_uninterrupted_and_loss_falls() {
    let tmp = tempfile::tempdir().unwrap();
    let c = corpus(tmp.path());
    let cfg = config(c.dir(), &tmp.path().join("run"), 8);

    let mut straight = Trainer::new(&cfg, &c, None).unwrap();
    let a: Vec<f32> = (0..8).map(|_| straight.train_step().unwrap().loss).collect();

    let mut first = Trainer::new(&cfg, &c, None).unwrap();
    let mut b: Vec<f32> = (0..4).map(|_| first.train_step().unwrap().loss).collect();
    let ck = tmp.path().join("ck");
    first.save(&ck).unwrap();
    drop(first);
    let mut resumed = Trainer::new(&cfg, &c, Some(&ck)).unwrap();
    assert_eq!(resumed.step, 4);
    b.extend((0..4).map(|_| resumed.train_step().unwrap().loss));
    assert_eq!(a, b, "resumed losses must equal the uninterrupted run's");
    assert_eq!(straight.store.data, resumed.store.data, "and so must the parameters");

    // The checkpoint loads and evaluates (baselines and model rows present, finite).
    let loaded = checkpoint::load(&ck).unwrap();
    assert_eq!(loaded.state.step, 4);
    let text = wbwam_stage1::batch::TextTable::open(&c, "hash-test", false).unwrap();
    let report = evaluate(&loaded.model, &loaded.store, &c, &text, &loaded.normalizer, &EvalOptions { steps: vec![2], noise_scales: vec![1.0], ..EvalOptions::default() }, &mut |_| {});
    assert!(report.windows > 0);
    assert_eq!(report.rows.len(), 3);
    assert!(report.rows.iter().all(|r| r.h16.is_finite() && r.h32.is_finite()));
    // Per source: the windows add up, and the window-weighted source means pool to the overall row.
    assert_eq!(report.by_source.iter().map(|s| s.windows).sum::<usize>(), report.windows);
    for (k, r) in report.rows.iter().enumerate() {
        let pooled = report.by_source.iter().map(|s| s.rows[k].h32 * s.windows as f64).sum::<f64>() / report.windows as f64;
        assert!((pooled - r.h32).abs() < 1e-9, "{}: pooled {pooled} vs {}", r.method, r.h32);
    }
}

#[test]
fn loss_falls_when_training_on_the_corpus() {
    let tmp = tempfile::tempdir().unwrap();
    let c = corpus(tmp.path());
    let cfg = config(c.dir(), &tmp.path().join("run"), 200);
    let mut t = Trainer::new(&cfg, &c, None).unwrap();
    let losses: Vec<f32> = (0..200).map(|_| t.train_step().unwrap().loss).collect();
    let head: f32 = losses[..20].iter().sum::<f32>() / 20.0;
    let tail: f32 = losses[180..].iter().sum::<f32>() / 20.0;
    println!("mean loss, first 20 steps {head:.4}, last 20 steps {tail:.4}");
    assert!(tail < 0.8 * head, "loss did not fall: {head} -> {tail}");
}

#[test]
fn missing_text_cache_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let c = corpus(tmp.path());
    let mut cfg = config(c.dir(), &tmp.path().join("run"), 2);
    cfg.data.encoder = "not-embedded".into();
    let err = Trainer::new(&cfg, &c, None).err().expect("must fail").to_string();
    assert!(err.contains("text embed"), "{err}");
}

#[test]
fn mirrored_training_resumes_exactly_and_conditions_on_mirrored_texts() {
    let tmp = tempfile::tempdir().unwrap();
    let c = corpus(tmp.path());
    let plain = config(c.dir(), &tmp.path().join("plain"), 6);
    let mut cfg = config(c.dir(), &tmp.path().join("run"), 6);
    cfg.data.mirror = true;

    let mut straight = Trainer::new(&cfg, &c, None).unwrap();
    let a: Vec<f32> = (0..6).map(|_| straight.train_step().unwrap().loss).collect();
    let mut first = Trainer::new(&cfg, &c, None).unwrap();
    let mut b: Vec<f32> = (0..3).map(|_| first.train_step().unwrap().loss).collect();
    let ck = tmp.path().join("ck");
    first.save(&ck).unwrap();
    drop(first);
    let mut resumed = Trainer::new(&cfg, &c, Some(&ck)).unwrap();
    b.extend((0..3).map(|_| resumed.train_step().unwrap().loss));
    assert_eq!(a, b, "a mirrored run resumes exactly (its mirror draws are part of each step's stream)");
    let mut unmirrored = Trainer::new(&plain, &c, None).unwrap();
    let u: Vec<f32> = (0..6).map(|_| unmirrored.train_step().unwrap().loss).collect();
    assert_ne!(a, u, "mirroring changes the batches");
    assert_eq!(checkpoint::load(&ck).unwrap().normalizer, Trainer::new(&cfg, &c, None).unwrap().normalizer, "the symmetric normalizer is saved");

    // A sequence whose text says a side is conditioned on the other side's text when mirrored.
    let table = wbwam_stage1::batch::TextTable::open(&c, "hash-test", true).unwrap();
    let cache = wbwam_text::cache::TextCache::open(c.dir(), "hash-test").unwrap();
    let (seq, text) = c
        .sequences()
        .iter()
        .enumerate()
        .find_map(|(i, e)| e.texts.first().filter(|t| wbwam_motion::mirror::mirror_text(t) != **t).map(|t| (i, t.clone())))
        .expect("the synthetic source has a text that says a side");
    let mut batch = table.batch(1);
    table.fill(seq, Some(0), true, 0, &mut batch);
    let (want, len) = cache.lookup(&wbwam_motion::mirror::mirror_text(&text)).unwrap();
    assert_eq!(&batch.tokens[..len * 8], want, "{text:?} mirrored");
    table.fill(seq, Some(0), false, 0, &mut batch);
    let (want, len) = cache.lookup(&text).unwrap();
    assert_eq!(&batch.tokens[..len * 8], want, "{text:?}");
}
