# Ray cluster launcher config for AWS (`ray up deploy/cluster-aws.yaml`; deploy/README.md, "Cluster launcher"): the
# cluster of cluster.yaml on EC2, with workers the autoscaler adds and removes. Needs AWS credentials where you run
# `ray up` (and boto3 there); Ray creates the key pair, a security group that lets the nodes reach each other and
# SSH in (nothing else), and the head's instance profile. tests/test_deploy.py validates this file with Ray's checks.
cluster_name: grasp-factory
provider:
  type: aws
  region: us-west-2
  availability_zone: us-west-2a,us-west-2b
  cache_stopped_nodes: false   # terminate idle workers instead of keeping stopped instances (and their disks)
auth:
  ssh_user: admin              # Debian's AMIs
max_workers: 8
upscaling_speed: 1.0
idle_timeout_minutes: 10
available_node_types:
  head:
    # The GCS, dashboard, autoscaler and driver; no generation tasks (--num-cpus=0 below).
    resources: {CPU: 0}
    node_config:
      InstanceType: m7i.xlarge   # 4 vCPU, 16 GiB
      # Debian 12 (Python 3.11, as the lock): the current AMI id of your region is the SSM parameter
      # /aws/service/debian/release/bookworm/latest/amd64.
      ImageId: ami-REPLACE-debian-12-amd64
      BlockDeviceMappings:
        - DeviceName: /dev/xvda
          Ebs: {VolumeSize: 64}
  worker:
    min_workers: 0
    max_workers: 8
    # Stated rather than detected (detection needs AWS access at validation time): memory is what 16 tasks reserve,
    # 16 x scheduler.memory_per_task_mb (1,500 MiB). The measured peak RSS of a task is 0.3-0.48 GB (deploy/README.md,
    # Sizing), so the instance's 32 GiB also holds the 2 GB object store and Ray's own processes.
    resources: {CPU: 16, memory: 25165824000}
    node_config:
      InstanceType: c7i.4xlarge  # 16 vCPU, 32 GiB
      ImageId: ami-REPLACE-debian-12-amd64
      BlockDeviceMappings:
        - DeviceName: /dev/xvda
          Ebs: {VolumeSize: 64}
      # Writing to s3://: give the workers (and the head, for merge) an instance profile that may write the bucket.
      # IamInstanceProfile: {Arn: arn:aws:iam::ACCOUNT_ID:instance-profile/grasp-factory-writer}
      # Spot workers are fine: a lost task is retried, and a lost job resumes (`factory resume`).
      # InstanceMarketOptions: {MarketType: spot}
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
  # The autoscaler on the head drives EC2 through boto3, which the factory's lock does not hold.
  - ~/grasp-factory/.venv/bin/pip install "boto3>=1.34"
worker_setup_commands: []

# Every Ray process with RAY_AUTH_MODE=token (a worker without it is refused; a head without it runs with no
# authentication at all). The dashboard and Jobs API on the head's loopback only: reach them with
# `ray dashboard deploy/cluster-aws.yaml` (an SSH tunnel to localhost:8265). --autoscaling-config starts the autoscaler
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
