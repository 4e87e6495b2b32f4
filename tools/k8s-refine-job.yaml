# Refine a whole KITTI tracking dataset as a Kubernetes Indexed Job: pod k gets
# JOB_COMPLETION_INDEX=k and refines the shard k/8 into its own folder on a shared volume.
# Afterwards: ttl merge /run/shard-*-of-8 --out /run/merged (a second Job, or by hand).
# Retried pods resume: finished sequences are skipped, interrupted ones redone.
apiVersion: batch/v1
kind: Job
metadata:
  name: ttl-refine
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimitPerIndex: 3
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: ttl
          image: registry.example.com/time-to-label:latest   # an image with the ttl binary
          command: ["/bin/sh", "-c"]
          args:
            - >-
              ttl refine /data/kitti/tracking --seq all
              --detections /data/detections
              --shard "${JOB_COMPLETION_INDEX}/8"
              --out "/run/shard-${JOB_COMPLETION_INDEX}-of-8"
          env:
            - name: RAYON_NUM_THREADS
              value: "4"
          resources:
            requests: { cpu: "4", memory: 4Gi }
            limits: { memory: 8Gi }
          volumeMounts:
            - { name: data, mountPath: /data, readOnly: true }
            - { name: run, mountPath: /run }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: kitti-data }
        - name: run
          persistentVolumeClaim: { claimName: ttl-run }
