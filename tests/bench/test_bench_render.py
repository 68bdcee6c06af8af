"""``lxl.bench.render``: the protocol record and the markdown report of the smoke run."""


def test_protocol(smoke_bench):
    res, _, _ = smoke_bench
    p = res["protocol"]
    for key in ("batch_size", "threads", "warmup_model", "warmup_lift", "runs_fast", "runs_literal", "runs_model",
                "statistic", "precisions", "view_transform_scope", "model_scope", "floor", "peak_memory"):
        assert key in p, key
    assert p["batch_size"] == 1 and p["quick"] is True
    assert p["overrides"] == ["experiment=smoke"] and p["allocator"] == "caching" and p["malloc_env"]


def test_targets_and_markdown(smoke_bench):
    res, md, stdout = smoke_bench
    assert any("lss pooling" in k for k in res["targets"])
    assert any("latency / floor" in k for k in res["targets"])
    assert "| view transform (lift) |" in md and "LXL (lxl_occupancy), fp32" in md and md in stdout
    assert set(res["view_transform"]) >= {"sampling", "lxl_occupancy", "lss_splat"} and res["targets"]
    for name in res["view_transform"]:
        assert f"| {name} | " in md, name
    for name in res["targets"]:
        assert f"| {name} | " in md, name
