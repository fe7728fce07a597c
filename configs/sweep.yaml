# A model sweep: every model fitted to every input, ranked by BIC; the winner is marked in the
# summary, manifest.json, sweep.json and index.html.
#   brdf-fit batch configs/sweep.yaml --workers 2
version: 1
output:
  dir: ../out/sweep
  name: "{stem}-{model}"
rank_by: bic
defaults:
  loss: log
  models:
    - lambert+phong
    - lambert+blinn-phong
    - lambert+blinn-phong-normalized
    - lambert+ggx*fresnel
    - lambert+beckmann*fresnel
  exports: [json]
inputs:
  - path: ../data/red-plastic.csv
  - path: ../data/blue-paint-slice.exr
