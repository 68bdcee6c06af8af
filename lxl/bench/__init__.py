"""``lxl-bench``: latency of the view transforms (fast vs literal), LSS pooling and the whole detector, with a
per-module breakdown, FLOPs, the compute floor and peak memory.

    lxl-bench [--preset paper|small|smoke] [--device cpu|cuda] [--json OUT] [--md OUT] [--quick]
              [--thresholds FILE] [--train] [--bootstrap] [--onnx]

Protocol (also written into the output):

* Batch size 1, one camera, synthetic inputs of the preset's real shapes (``paper`` = ``experiment=lxl_vod``:
  1952x1216 padded image, C_I = 384, levels 152x244 / 76x122 / 38x61, D = 60, 160x160x5 voxels). Threads: torch's
  intra-op threads (all cores unless ``--threads``). Every timing is the median (with min and max) over ``runs``
  timed repetitions after ``warmup`` untimed ones; CUDA timings synchronise before reading the clock.
* View transforms: each registered plugin is built from its Hydra config with ``impl: fast`` and ``impl: literal``;
  what is timed is the *lift*: the plugin's forward with the height-compression convs replaced by an identity, so
  it includes the projection / look-up table, sampling, depth and occupancy weighting, any plugin-specific work
  (``crn_occupancy``'s voxelisation + 3-D occupancy convs, ``depth_supervised``'s depth loss) and the fold into the
  layout the first compression conv reads — everything that differs between the two implementations. Inputs are
  contiguous (B, N, C, h, w) features, depth probabilities and a voxel occupancy. "fwd" runs in
  ``torch.inference_mode``; "fwd+bwd" adds the backward of a fixed random output gradient (in the output's memory
  format) to features, depth probabilities and occupancy. The calibration's look-up table is built in the warm-up (the
  calibration is fixed); its build time is reported separately.
* LSS pooling: ``lss_splat``'s ``pool_fast`` (cached BEVPool-v2 ranks + ``embedding_bag``) vs ``pool_literal``
  (materialise the lifted frustum, then ``index_add``), forward only.
* Whole model (LXL with ``lxl_occupancy``, and LXL-R): ``Detector.predict`` on one synthetic frame (1024 radar
  points) in eval mode under ``torch.inference_mode``, in fp32 and (optionally) bf16 autocast. The module breakdown
  comes from forward pre/post hooks on the stage modules (no timing code in any forward); "decode+NMS" is the
  end-to-end time minus the hooked modules. FLOPs: ``torch.utils.flop_counter.FlopCounterMode`` over one extra
  run, attributed to modules by the same hooks. Floor = sum over modules of conv FLOPs / measured conv throughput
  + matmul FLOPs / measured matmul throughput (the best of a few shapes and memory formats, measured in the same
  run and precision); ``floor_ratio = latency / floor``. Peak memory: each model runs in a fresh subprocess and
  reports ``resource.getrusage`` max-RSS growth from just before the first inference to the end (CPU; includes
  the allocator's retained pages), or ``torch.cuda.max_memory_allocated`` on CUDA.
* Isolation: every section (each plugin, the LSS pooling, each model) runs in a fresh spawned process (a clean
  heap, its own max-RSS, a data-segment cap of 80% of the memory available at start).
* Allocator: ``--allocator caching`` (default) runs the measuring processes with glibc told never to ``mmap`` and
  to keep freed memory (``MALLOC_MMAP_MAX_=0``, ``MALLOC_TRIM_THRESHOLD_`` = 1 GiB), i.e. a caching allocator as a
  CPU deployment would use (jemalloc, tcmalloc; PyTorch's CPU tuning guide recommends one); it costs memory (freed
  blocks are kept and fragment), so the literal LSS backward can hit the cap. ``--allocator system`` measures
  glibc's defaults: every tensor of 32 MB or more is a fresh ``mmap`` whose first touch page-faults (~0.25 ms per
  MB on a 2-vCPU VM), which weighs on memory-bound ops (the lifts, in both implementations, and the height
  compression's 0.4 GB input at the paper config). The matmul / conv throughput is measured in such a process too.
* Precision check (``--ap-steps``; skipped with ``--quick`` or when bf16 is unsupported): the ``small`` preset
  trained in fp32 (800 steps) on the train split of a dedicated synthetic set (450 frames, >= 200 valid GT objects
  of every class in the protocol's primary region, so that the official AP is not capped by the low-GT-count
  quantisation), then evaluated on it with the same weights in fp32 and under bf16 autocast; the AP of every
  region with >= 200 GT per class and the detections' agreement are judged against the explicit
  ``PrecisionTolerance`` read from the thresholds file, which the output records.
* ONNX (``--onnx``; CPU and fp32 only, ``--device cuda`` is refused): LXL (``lxl_occupancy``) and LXL-R at the
  chosen preset, each in a fresh process: exported (:func:`lxl.deploy.onnx.export`, timed: trace + write; file
  size), then on the same frame (1024 radar points) and in the same process, with the same number of intra-op
  threads (torch's ``get_num_threads()`` = onnxruntime's ``intra_op_num_threads``, inter-op 1), torch eager
  ``torch_task_outputs`` (pillarisation through the head's convolutions, the model's own fast lift,
  ``inference_mode``, ``channels_last`` as ``--channels-last``) against ``OnnxDetector.raw`` (the same torch
  pillarisation, then the graph with the literal lift): both include the pillarisation, neither the head's decoding
  and NMS. All torch runs first, then all onnxruntime runs, ``warmup`` + median (min, max) of ``runs`` each (the
  model section's counts). Parity on that frame: the head maps' max relative error (onnxruntime vs
  ``torch_task_outputs``) and whether the detections after NMS are the same (count, labels and, matched one to one
  per label since equal scores may leave NMS in either order, boxes within rtol = atol = 1e-4, scores within
  rtol 1e-4, atol 1e-5). Weights are random (seed 0): a latency and parity check, not an accuracy one.
* Thresholds: the targets (lift and LSS pooling speed-ups, latency / floor) and the precision check's tolerance
  are data, ``conf/bench.yaml`` (``--thresholds FILE`` to judge against others); the library takes them as
  parameters.

Modules, one job each: ``common`` (timing, the shared constants, the fresh-process runner; imports no other
module of the package), ``machine`` (CPU / device facts, matmul and conv throughput, memory), ``lift`` (the view
transforms' lifts and LSS pooling), ``model`` (whole-model latency, breakdown, FLOPs, floor), ``precision`` (the
bf16-vs-fp32 AP check), ``onnx`` (onnxruntime vs torch eager on the exported graph's scope), ``targets`` (the
thresholds file and the judgement against it), ``render`` (protocol and markdown), ``cli`` (``lxl-bench``: the
only module that calls the others' entry points; no module imports it).
"""
