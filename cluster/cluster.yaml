# Ray cluster launcher config (AWS) for rma3c-ray sweeps: one head (schedules no trials) + autoscaled CPU workers.
#
#   ray get-auth-token --generate            # once, on your machine: ~/.ray/auth_token (copied to every node below)
#   ray up cluster/cluster.yaml              # from the repository root (file_mounts syncs this checkout)
#   ray dashboard cluster/cluster.yaml       # SSH port-forward: the dashboard stays on the head's 127.0.0.1:8265
#   ray exec cluster/cluster.yaml 'cd ~/rma3c-ray && RAY_AUTH_MODE=token ~/venv/bin/rma3c-ray sweep \
#       sweeps/paper.yaml --address auto --tracking-uri http://MLFLOW_HOST:5000 --out /shared/sweeps_out'
#   ray down cluster/cluster.yaml
#
# Before `ray up`: set region/AMI/subnets/instance types for your account, create the EFS file system mounted on
# /shared (sweep output dirs and checkpoints must be on a filesystem every node sees; cluster/README.md), and run
# the shared MLflow server (and the Optuna database) somewhere the nodes reach. Token authentication is ON
# (RAY_AUTH_MODE=token on every node).
# Network: no node has a public IP (use_internal_ips, private subnets: run `ray up` from a machine in the VPC,
# over a VPN or through a bastion), and every node is in one security group made beforehand by
#   cluster/aws-security-group.sh VPC_ID SSH_CIDR     (e.g. 10.0.0.0/16: where `ray up` runs from)
# which admits SSH from SSH_CIDR only and everything else only from the group itself. (The launcher's own
# group, made when SecurityGroupIds is absent, opens SSH to 0.0.0.0/0.)
cluster_name: rma3c

max_workers: 8
upscaling_speed: 1.0
idle_timeout_minutes: 10

provider:
  type: aws
  region: us-west-2
  availability_zone: us-west-2a
  cache_stopped_nodes: false  # terminate, don't stop: no stale disks with checkpoints left behind
  use_internal_ips: true      # private IPs only; the launcher connects to them (VPN / bastion / in-VPC host)

auth:
  ssh_user: ubuntu
  # ssh_private_key: ~/.ssh/rma3c.pem   # with KeyName in node_config; default: the launcher creates a key pair

available_node_types:
  head:
    resources: {CPU: 0}  # the sweep driver, MLflow client and Tune controller only; trials run on workers
    node_config:
      InstanceType: m7i.xlarge
      ImageId: ami-0aff18ec83b712f05  # Ubuntu 22.04 LTS, us-west-2: replace with a current image of your region
      SubnetIds: [subnet-PRIVATE]     # a private subnet (no public IP mapping) of the VPC
      SecurityGroupIds: [sg-RMA3C]    # printed by cluster/aws-security-group.sh
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs: {VolumeSize: 100, VolumeType: gp3, Encrypted: true}
  cpu_worker:
    min_workers: 1
    max_workers: 8
    resources: {}  # all vCPUs: one trial per CPU (sweep files set resources.cpus_per_trial)
    node_config:
      InstanceType: c7i.4xlarge
      ImageId: ami-0aff18ec83b712f05
      SubnetIds: [subnet-PRIVATE]
      SecurityGroupIds: [sg-RMA3C]
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs: {VolumeSize: 100, VolumeType: gp3, Encrypted: true}

head_node_type: head

# This checkout (run `ray up` from the repository root) and the Ray token. Nothing else of your machine is copied.
file_mounts:
  ~/rma3c-ray: ./
  ~/.ray/auth_token: ~/.ray/auth_token
rsync_exclude:
  - "**/.git"
  - "**/.git/**"
  - ".venv"
  - "mlflow.db"
  - "optuna.db"
  - "mlruns"
  - "mlartifacts"
  - "runs"
  - "sweeps_out"
  - "tune_out"
  - "**/__pycache__"

initialization_commands: []

setup_commands:
  - sudo apt-get update -q && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -q python3-venv python3-pip nfs-common
  - chmod 600 ~/.ray/auth_token
  - test -x ~/venv/bin/python || python3 -m venv ~/venv
  - ~/venv/bin/pip install -q --upgrade pip
  # torch first, the CPU wheel: a bare "torch" requirement would pull a multi-GB CUDA build
  - ~/venv/bin/pip install -q "torch==2.13.0" --index-url https://download.pytorch.org/whl/cpu
  # ray[default] for the dashboard and autoscaler; psycopg2 for a PostgreSQL Optuna storage
  - cd ~/rma3c-ray && ~/venv/bin/pip install -q -e . "ray[default]==2.60.0" psycopg2-binary
  # shared filesystem for sweep output dirs (checkpoints, sweep.json): EFS, replace the file system id
  - sudo mkdir -p /shared && (mountpoint -q /shared || sudo mount -t nfs4 -o nfsvers=4.1,rsize=1048576,wsize=1048576,hard,timeo=600,retrans=2 fs-XXXXXXXX.efs.us-west-2.amazonaws.com:/ /shared) && sudo chown ubuntu /shared

head_setup_commands: []
worker_setup_commands: []

head_start_ray_commands:
  - ~/venv/bin/ray stop
  - >-
    ulimit -n 65536;
    RAY_AUTH_MODE=token ~/venv/bin/ray start --head --port=6379 --object-manager-port=8076
    --dashboard-host 127.0.0.1 --dashboard-port 8265
    --autoscaling-config=~/ray_bootstrap_config.yaml --disable-usage-stats

worker_start_ray_commands:
  - ~/venv/bin/ray stop
  - >-
    ulimit -n 65536;
    RAY_AUTH_MODE=token ~/venv/bin/ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076
    --disable-usage-stats
