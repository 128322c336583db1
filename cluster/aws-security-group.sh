#!/usr/bin/env bash
# The security group of cluster/cluster.yaml's nodes: SSH (22) from one CIDR only, every port between the
# group's own members (Ray's GCS, raylets, object managers, workers), nothing else. Prints the group id to put
# in cluster.yaml's SecurityGroupIds. Needs the AWS CLI with credentials for the account.
#   cluster/aws-security-group.sh VPC_ID SSH_CIDR [GROUP_NAME]      e.g. vpc-0abc 10.0.0.0/16
set -euo pipefail
usage() { echo "usage: $0 VPC_ID SSH_CIDR [GROUP_NAME]   (SSH_CIDR: where ray up connects from, e.g. 10.0.0.0/16)" >&2; exit 2; }
[ $# -ge 2 ] && [ $# -le 3 ] || usage
vpc=$1 cidr=$2 name=${3:-rma3c-ray}
[[ $vpc =~ ^vpc-[0-9a-f]{8,17}$ ]] || { echo "aws-security-group.sh: VPC_ID must look like vpc-0123abcd, got '$vpc'" >&2; exit 2; }
# an IPv4 CIDR with a prefix; the whole internet is refused: SSH open to the world is what this script avoids
if ! [[ $cidr =~ ^([0-9]{1,3})\.([0-9]{1,3})\.([0-9]{1,3})\.([0-9]{1,3})/([0-9]{1,2})$ ]]; then
  echo "aws-security-group.sh: SSH_CIDR must be an IPv4 CIDR such as 10.0.0.0/16, got '$cidr'" >&2; exit 2
fi
for i in 1 2 3 4; do
  (( BASH_REMATCH[i] <= 255 )) || { echo "aws-security-group.sh: SSH_CIDR has an octet above 255: '$cidr'" >&2; exit 2; }
done
prefix=${BASH_REMATCH[5]}
(( prefix <= 32 )) || { echo "aws-security-group.sh: SSH_CIDR prefix must be 0..32, got /$prefix" >&2; exit 2; }
if (( prefix < 8 )); then
  echo "aws-security-group.sh: SSH_CIDR /$prefix admits (nearly) the whole internet; give the network ray up runs from" >&2
  exit 2
fi
[[ $name =~ ^[A-Za-z0-9_.-]{1,64}$ ]] || { echo "aws-security-group.sh: GROUP_NAME must be letters, digits, _ . -" >&2; exit 2; }
command -v aws >/dev/null || { echo "aws-security-group.sh: the AWS CLI (aws) is not installed" >&2; exit 2; }

sg=$(aws ec2 create-security-group --vpc-id "$vpc" --group-name "$name" \
      --description "rma3c-ray nodes: SSH from $cidr, all ports within the group" --query GroupId --output text)
aws ec2 authorize-security-group-ingress --group-id "$sg" \
    --ip-permissions "IpProtocol=tcp,FromPort=22,ToPort=22,IpRanges=[{CidrIp=$cidr,Description=ray-up-ssh}]" >/dev/null
aws ec2 authorize-security-group-ingress --group-id "$sg" \
    --ip-permissions "IpProtocol=-1,UserIdGroupPairs=[{GroupId=$sg,Description=ray-intra-cluster}]" >/dev/null
echo "$sg"
