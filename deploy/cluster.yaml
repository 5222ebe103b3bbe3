# Ray cluster launcher config for machines you already have (`ray up deploy/cluster.yaml`; deploy/README.md,
# "Cluster launcher"). cluster-aws.yaml and cluster-gcp.yaml are the same cluster on AWS and GCP. Each node: Debian 12
# or another Linux whose python3 is 3.11 (or set PYTHON for scripts/setup.sh), SSH for `auth.ssh_user`, passwordless
# sudo (setup.sh installs Mesa's libraries). tests/test_deploy.py validates this file with Ray's own config checks.
cluster_name: grasp-factory
provider:
  type: local
  head_ip: HEAD_IP                       # replace: the head's address on the cluster's private network
  worker_ips: [WORKER_IP_1, WORKER_IP_2]
auth:
  ssh_user: ubuntu
  # ssh_private_key: ~/.ssh/id_ed25519   # if the nodes need a key: `ray up` also gives it to the head's autoscaler
# With a fixed list of machines, `ray up` starts every worker; the autoscaler (on the head, below) restarts lost ones.
max_workers: 2
idle_timeout_minutes: 10

# The repository and the Ray token go to the same place on every node, in the SSH user's home (writable without
# sudo). The repository is uploaded from the launching machine's checkout without its virtual environment and outputs
# (rsync_exclude, and everything .gitignore names): each node builds its own .venv from the lock file, and the head
# forwards the mounts to new workers from its copy, where .venv exists. The token file is never in the repository.
file_mounts:
  ~/grasp-factory: .
  ~/.ray/auth_token: ~/.ray/auth_token   # made once with `ray get-auth-token --generate` (deploy/README.md, Security)
rsync_exclude:
  - .venv/
  - out/
  - "**/.git"
rsync_filter:
  - .gitignore

setup_commands:
  - chmod 600 ~/.ray/auth_token
  - cd ~/grasp-factory && bash scripts/setup.sh --runtime
head_setup_commands: []
worker_setup_commands: []

# Every Ray process with RAY_AUTH_MODE=token (a worker without it is refused; a head without it runs with no
# authentication at all). The dashboard and Jobs API on the head's loopback only: reach them with
# `ray dashboard deploy/cluster.yaml` (an SSH tunnel to localhost:8265). --autoscaling-config starts the autoscaler
# on the head with the config `ray up` uploads there. --num-cpus=0: generation tasks run on the workers, the head keeps
# the GCS, the dashboard, the autoscaler and the driver.
head_start_ray_commands:
  - ~/grasp-factory/.venv/bin/ray stop
  - >-
    ulimit -n 65536;
    RAY_AUTH_MODE=token ~/grasp-factory/.venv/bin/ray start --head --port=6379 --num-cpus=0
    --dashboard-host=127.0.0.1 --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ~/grasp-factory/.venv/bin/ray stop
  - >-
    ulimit -n 65536;
    RAY_AUTH_MODE=token ~/grasp-factory/.venv/bin/ray start --address=$RAY_HEAD_IP:6379
