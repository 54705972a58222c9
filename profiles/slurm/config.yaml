# SLURM cluster runs through Snakemake's own executor (snakemake-executor-plugin-slurm, pinned in
# requirements.txt):  snakemake --executor slurm --profile profiles/slurm
# Resources come from each rule (threads, mem_mb, runtime in minutes, gpu for nerf); set the account and
# partition of your site below or with --default-resources on the command line.
executor: slurm
# Jobs in the queue or running at once.
jobs: 50
# Seconds to wait for outputs to appear on a shared file system after a job ends.
latency-wait: 60
rerun-incomplete: true
printshellcmds: true
show-failed-logs: true
default-resources:
  mem_mb: 2000
  runtime: 30
  # slurm_account: "lab-ent"     # your site's account, if it needs one
  # slurm_partition: "cpu"
# On a GPU partition, with `nerf: device: cuda` in the config:
# set-resources:
#   nerf:
#     slurm_partition: "gpu"
#     slurm_extra: "'--gres=gpu:1'"
