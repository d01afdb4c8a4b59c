"""Progress within a sample (aquastereo.progress)."""


def test_steps_within_a_sample_are_reported_to_a_listener():
    """Long renders say which step they are in (the generate bar shows it); nobody listening: silent."""
    from aquastereo.generate import GenerateConfig, plan, render_sample
    from aquastereo.sources import open_source
    from aquastereo.progress import listening, report

    report("nobody listens: no effect")
    cfg = GenerateConfig(out="unused", source="procedural:48x64", num=1, renderer="analytic", water="II")
    item = plan(cfg, None)[0]
    steps = []
    with listening(steps.append):
        render_sample(cfg, item, open_source(cfg.source, 0).get(item.source_index))
    assert steps[0] == f"{item.id}: rendering (analytic)"
    assert f"{item.id}: both views: direct light" in steps
    for view in ("left", "right"):
        assert f"{item.id}: {view} view: veil" in steps
    assert steps[-1] == f"{item.id}: encoding and checksums"
