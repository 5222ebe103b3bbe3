# Ray cluster launcher config (`ray up deploy/cluster.yaml`): a starting point, fill in the provider.
cluster_name: grasp-factory
max_workers: 8
idle_timeout_minutes: 10
provider:
  type: local            # replace with aws / gcp / azure and their fields
  head_ip: HEAD_IP
  worker_ips: [WORKER_IP_1, WORKER_IP_2]
auth:
  ssh_user: ubuntu
file_mounts:
  /opt/grasp-factory: .
setup_commands:
  - cd /opt/grasp-factory && bash scripts/setup.sh
head_start_ray_commands:
  - ray stop
  - /opt/grasp-factory/.venv/bin/ray start --head --port=6379 --dashboard-host=127.0.0.1
worker_start_ray_commands:
  - ray stop
  - /opt/grasp-factory/.venv/bin/ray start --address=$RAY_HEAD_IP:6379
