# Ray cluster launcher config for GCP (`ray up deploy/cluster-gcp.yaml`; deploy/README.md, "Cluster launcher"): the
# cluster of cluster.yaml on Compute Engine, with workers the autoscaler adds and removes. Needs `gcloud auth
# application-default login` where you run `ray up` (and google-api-python-client there); Ray creates the SSH key,
# the head's service account and a firewall rule for the nodes. tests/test_deploy.py validates this file with Ray's
# checks.
cluster_name: grasp-factory
provider:
  type: gcp
  region: us-west1
  availability_zone: us-west1-a
  project_id: REPLACE-your-project-id
auth:
  ssh_user: ubuntu
max_workers: 8
upscaling_speed: 1.0
idle_timeout_minutes: 10
available_node_types:
  head:
    # The GCS, dashboard, autoscaler and driver; no generation tasks (--num-cpus=0 below).
    resources: {CPU: 0}
    node_config:
      machineType: n2-standard-4   # 4 vCPU, 16 GB
      disks:
        - boot: true
          autoDelete: true
          type: PERSISTENT
          initializeParams:
            diskSizeGb: 64
            sourceImage: projects/debian-cloud/global/images/family/debian-12   # Python 3.11, as the lock
  worker:
    min_workers: 0
    max_workers: 8
    # As in cluster-aws.yaml: memory is 16 x scheduler.memory_per_task_mb (1,500 MiB); the measured peak RSS of a
    # task is 0.3-0.48 GB (deploy/README.md, Sizing).
    resources: {CPU: 16, memory: 25165824000}
    node_config:
      machineType: n2-standard-16  # 16 vCPU, 64 GB
      disks:
        - boot: true
          autoDelete: true
          type: PERSISTENT
          initializeParams:
            diskSizeGb: 64
            sourceImage: projects/debian-cloud/global/images/family/debian-12
      # Writing to gs://: a service account that may write the bucket.
      serviceAccounts:
        - email: REPLACE-writer@REPLACE-your-project-id.iam.gserviceaccount.com
          scopes: [https://www.googleapis.com/auth/cloud-platform]
      # Preemptible workers are fine: a lost task is retried, and a lost job resumes (`factory resume`).
      # scheduling: [{preemptible: true}]
head_node_type: head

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
head_setup_commands:
  # The autoscaler on the head drives GCE through Google's API client, which the factory's lock does not hold.
  - ~/grasp-factory/.venv/bin/pip install "google-api-python-client>=2.100" "google-auth>=2.20"
worker_setup_commands: []

# Every Ray process with RAY_AUTH_MODE=token (a worker without it is refused; a head without it runs with no
# authentication at all). The dashboard and Jobs API on the head's loopback only: reach them with
# `ray dashboard deploy/cluster-gcp.yaml` (an SSH tunnel to localhost:8265). --autoscaling-config starts the autoscaler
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
