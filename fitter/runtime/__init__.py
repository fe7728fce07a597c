"""The plumbing every layer stands on, and none of the physics: 64-bit JAX per call (:mod:`.x64`),
the compile cache and the stored programs (:mod:`.cache`, :mod:`.programs`), padded shapes
(:mod:`.shapes`), imports on a thread (:mod:`.prewarm`), stage timing, atomic writes, safe names,
the one registry type, lazy package attributes and the process's quick exit (:mod:`.teardown`).
Nothing here imports the domain packages (io, models, fit, presets, report, ...)."""
