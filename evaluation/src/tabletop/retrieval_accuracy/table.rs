//! The printed table of `bench retrieval`.

use super::starts::{START_KINDS, kind_of};
use super::{RetrievalReport, Variant, VariantFigures};
use crate::tabletop::objects::Role;
use std::fmt::Write;

/// The printed table: accuracy per object and variant, then per group, margins and the
/// error ratios against the whole-frame CLS.
pub fn table(r: &RetrievalReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "retrieval accuracy on the tabletop trials' start frames ({} trials per object, seed {}, {} px input, provider {}, sensor noise {}, {} distractors)",
        r.trials,
        r.seed,
        r.input_size,
        r.provider,
        if r.noise { "on" } else { "off" },
        r.distractors
    );
    let _ = write!(s, "{:<28} {:<10} {:<6}", "object", "class", "role");
    for v in Variant::ALL {
        let _ = write!(s, " {:>12}", v.name());
    }
    let _ = writeln!(s, "  fallback");
    for o in &r.objects {
        let role = match o.role {
            Role::Train => "train",
            Role::Unseen => "unseen",
            Role::Distractor => "distractor",
        };
        let _ = write!(s, "{:<28} {:<10} {:<6}", o.object, o.class, role);
        for c in &o.correct {
            let _ = write!(s, " {:>12}", format!("{c}/{}", o.trials));
        }
        let _ = write!(s, "  {}", o.fallbacks);
        if o.not_started > 0 {
            let _ = write!(s, " ({} not located)", o.not_started);
        }
        if o.on_distractor > 0 {
            let _ = write!(s, " ({} started over a distractor)", o.on_distractor);
        }
        let _ = writeln!(s);
    }
    let line = |s: &mut String, name: &str, f: &dyn Fn(&VariantFigures) -> String| {
        let _ = write!(s, "{name:<46}");
        for v in &r.variants {
            let _ = write!(s, " {:>12}", f(v));
        }
        let _ = writeln!(s);
    };
    line(&mut s, "accuracy, all", &|v| format!("{:.3}", v.overall));
    line(&mut s, "accuracy, train", &|v| format!("{:.3}", v.train));
    line(&mut s, "accuracy, unseen", &|v| format!("{:.3}", v.unseen));
    line(&mut s, "median margin (same - other class)", &|v| {
        v.margin_median.map_or("-".into(), |m| format!("{m:+.3}"))
    });
    let whole_err = 1.0 - r.variants[0].overall;
    line(&mut s, "errors vs whole (ratio)", &|v| {
        let err = 1.0 - v.overall;
        if err <= 0.0 {
            "0 errors".into()
        } else {
            format!("{:.2}x", err / whole_err.max(f64::EPSILON))
        }
    });
    for t in &r.turned {
        let _ = writeln!(
            s,
            "{} with the demos at {} turns: all {:.3}, train {:.3}, unseen {:.3} (as they lay: {:.3} / {:.3} / {:.3})",
            t.variant.name(),
            r.turns,
            t.overall,
            t.train,
            t.unseen,
            r.variants[Variant::of_kind(kind_of(t.variant))].overall,
            r.variants[Variant::of_kind(kind_of(t.variant))].train,
            r.variants[Variant::of_kind(kind_of(t.variant))].unseen,
        );
    }
    for rule in &r.start_rules {
        let _ = writeln!(
            s,
            "start over the blob most like a demo by {}{}{}: over a distractor in {} of {} starts among several blobs ({} of the {} unseen)",
            rule.variant.name(),
            if rule.turned { ", demos turned" } else { "" },
            if rule.negatives {
                ", less its nearest known negative"
            } else {
                ""
            },
            rule.over_distractor,
            rule.starts,
            rule.unseen_over_distractor,
            rule.unseen_starts,
        );
    }
    let _ = writeln!(
        s,
        "retrieval by default (supervisor task, bench tabletop's DINOBot and VINN): `{}` = {}{}",
        r.kind.name(),
        Variant::ALL[Variant::of_kind(r.kind)].name(),
        if r.turns > 1 && START_KINDS.contains(&r.kind) {
            format!(", the demos at {} turns (the per-class figures)", r.turns)
        } else {
            String::new()
        }
    );
    let _ = writeln!(s, "per class of the live object, default embedding:");
    for c in &r.per_class {
        let _ = writeln!(
            s,
            "  {:<12} {:.2} of {:>3}{}",
            c.class,
            c.accuracy,
            c.trials,
            if c.confused_with.is_empty() {
                String::new()
            } else {
                format!("; retrieved instead: {}", c.confusions())
            }
        );
    }
    for d in &r.demo_fallbacks {
        let _ = writeln!(s, "demo without an object crop (embedded whole): {d}");
    }
    let ms = |m: Option<f64>| m.map_or("-".into(), |m| format!("{m:.0} ms"));
    let _ = writeln!(
        s,
        "one live view, median: default embedding {}, whole-frame CLS {}; ranking the {} \
         demos by the default {}",
        ms(r.default_ms_median),
        ms(r.whole_ms_median),
        r.demos,
        r.rank_ms_median
            .map_or("-".into(), |m| format!("{m:.1} ms"))
    );
    let _ = writeln!(
        s,
        "embedding every variant of one view: {} ms median; {:.0} s wall, load average {:.1} \
         at the start",
        r.embed_ms_median.map_or("-".into(), |m| format!("{m:.0}")),
        r.wall_s,
        r.load_average
    );
    s
}
