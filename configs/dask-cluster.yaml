# The same kind of job on a Dask cluster. Without 'scheduler', a LocalCluster with 'workers'
# processes starts on this machine; with it (or with --scheduler tcp://host:8786) every fit goes to
# that cluster. The workers need brdf-fitter installed and must see these paths (shared filesystem).
#   brdf-fit batch configs/dask-cluster.yaml
#   brdf-fit batch configs/dask-cluster.yaml --scheduler tcp://scheduler.lab:8786
version: 1
executor: dask
workers: 2
# scheduler: tcp://scheduler.lab:8786
output:
  dir: ../out/dask
defaults:
  model: lambert+ggx*fresnel
  loss: log
  exports: [json, mitsuba]
inputs:
  - path: ../data/*.binary.gz
  - path: ../data/red-plastic.csv
    model: lambert+ggx*dielectric
  - path: ../data/blue-paint-slice.exr
    model: lambert+blinn-phong-normalized
