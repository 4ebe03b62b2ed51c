# `ray up` config for an on-premise cluster of machines you already have (Ray's "local"
# provider): one head, the listed workers, every node with vslam-workbench[cluster] installed.
# Validated against the installed Ray's autoscaler schema by tests/tuning/test_ray_cluster.py.
#
#   ray up examples/ray-cluster-onprem.yaml            # start (ssh to every node)
#   vslam sweep synthetic:lemniscate --executor ray --ray-address HEAD_IP:6379 --out sweep_out
#   ray down examples/ray-cluster-onprem.yaml          # stop
#
# Runs write on their node and their files come back to the driver's --out; a real sequence
# path must exist on every node at the same path, or pass --ship-data.
cluster_name: vslam-sweep

provider:
  type: local
  head_ip: 192.168.1.10          # replace: the head machine
  worker_ips: [192.168.1.11, 192.168.1.12]   # replace: the worker machines

auth:
  ssh_user: vslam                # replace: a user that can ssh to every node without a password
  # ssh_private_key: ~/.ssh/id_ed25519

# The local provider's nodes are all there: no autoscaling beyond the listed workers.
max_workers: 2
upscaling_speed: 1.0
idle_timeout_minutes: 5

# The same package (and Python) on every node: the Ray task runs that node's `python -m vslam.cli`.
setup_commands:
  - python3 -m venv ~/vslam-venv
  - ~/vslam-venv/bin/pip install -q 'vslam-workbench[cluster]'

head_start_ray_commands:
  - ~/vslam-venv/bin/ray stop
  - ulimit -c unlimited; ~/vslam-venv/bin/ray start --head --port=6379 --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ~/vslam-venv/bin/ray stop
  - ~/vslam-venv/bin/ray start --address=$RAY_HEAD_IP:6379

file_mounts: {}
cluster_synced_files: []
file_mounts_sync_continuously: false
rsync_exclude: []
rsync_filter: []
