# The README's main job: every shipped sample in ../data, fitted, exported and reported.
#   brdf-fit batch configs/demo.yaml        (paths here are relative to this file)
# Results: out/demo/ at the repository root -- NAME.fit.json, presets, NAME.report.html, index.html.
version: 1
description: fitter demo on the shipped sample data
output:
  dir: ../out/demo
  name: "{stem}"
defaults:
  loss: log
  uncertainty: laplace
  exports: [json, mitsuba, osl, vex]   # add mtlx with the validate extra (MaterialX)
  report: true
rank_by: aic
inputs:
  - path: ../data/gold-ggx.binary.gz          # MERL table, 1.1 M bins
    model: lambert+ggx*fresnel
  - path: ../data/red-plastic.csv             # scattered gonio samples: which lobe fits best?
    models: [lambert+ggx*dielectric, lambert+beckmann*dielectric, lambert+blinn-phong-normalized]
  - path: ../data/blue-paint-slice.exr        # theta_h x theta_d EXR slice
    model: lambert+blinn-phong-normalized
  - path: ../data/grey-felt.alta              # ALTA text, one channel
    model: lambert+beckmann*dielectric
  - path: ../data/office-paper__nix_export.csv  # spectrophotometer scan -> Lambert albedo in linear sRGB
    model: lambert
    exports: [json, mitsuba]
