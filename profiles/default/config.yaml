# Local runs (picked up automatically as the workflow's profile; flags on the command line win).
cores: 2
rerun-incomplete: true
printshellcmds: true
show-failed-logs: true
default-resources:
  mem_mb: 2000
  runtime: 30
