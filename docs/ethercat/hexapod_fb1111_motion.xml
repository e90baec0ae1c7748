<?xml version="1.0" encoding="UTF-8"?>
<!-- Generated from ethercat_layout.json (hexapod-ethercat v1, sha256 17a61a6148dfeb84b1a228016b9c1b6048ac20f70e63bfcc391fc2d45e9940b2); do not edit: regenerate it with the write-esi option of hexapod ecat-sim. Units and scales of the entries are in the entry names: physical value = raw * scale. -->
<EtherCATInfo Version="1.6">
  <Vendor><Id>#x00000002</Id><Name>Beckhoff Automation GmbH</Name></Vendor>
  <Descriptions>
    <Groups><Group><Type>Hexapod</Type><Name>Hexapod robot I/O</Name></Group></Groups>
    <Devices>
      <Device Physics="YY">
        <Type ProductCode="#x48580002" RevisionNo="#x00000001">FB1111 Motion</Type>
        <Name>FB1111 Motion: 18 joint encoders, 18 Hall motor encoders, 18 current-controlled drives, E-stop</Name>
        <GroupType>Hexapod</GroupType>
        <Fmmu>Outputs</Fmmu>
        <Fmmu>Inputs</Fmmu>
        <Sm StartAddress="#x1000" ControlByte="#x64" DefaultSize="38" Enable="1">Outputs</Sm>
        <Sm StartAddress="#x1200" ControlByte="#x20" DefaultSize="148" Enable="1">Inputs</Sm>
        <RxPdo Fixed="1" Mandatory="1" Sm="2">
          <Index>#x1600</Index><Name>Outputs</Name>
          <Entry><Index>#x7000</Index><SubIndex>1</SubIndex><BitLen>16</BitLen><Name>current 0 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>2</SubIndex><BitLen>16</BitLen><Name>current 1 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>3</SubIndex><BitLen>16</BitLen><Name>current 2 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>4</SubIndex><BitLen>16</BitLen><Name>current 3 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>5</SubIndex><BitLen>16</BitLen><Name>current 4 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>6</SubIndex><BitLen>16</BitLen><Name>current 5 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>7</SubIndex><BitLen>16</BitLen><Name>current 6 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>8</SubIndex><BitLen>16</BitLen><Name>current 7 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>9</SubIndex><BitLen>16</BitLen><Name>current 8 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>10</SubIndex><BitLen>16</BitLen><Name>current 9 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>11</SubIndex><BitLen>16</BitLen><Name>current 10 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>12</SubIndex><BitLen>16</BitLen><Name>current 11 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>13</SubIndex><BitLen>16</BitLen><Name>current 12 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>14</SubIndex><BitLen>16</BitLen><Name>current 13 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>15</SubIndex><BitLen>16</BitLen><Name>current 14 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>16</SubIndex><BitLen>16</BitLen><Name>current 15 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>17</SubIndex><BitLen>16</BitLen><Name>current 16 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7000</Index><SubIndex>18</SubIndex><BitLen>16</BitLen><Name>current 17 [0.001 A]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x7001</Index><SubIndex>1</SubIndex><BitLen>16</BitLen><Name>control [1 bits]</Name><DataType>UINT</DataType></Entry>
        </RxPdo>
        <TxPdo Fixed="1" Mandatory="1" Sm="3">
          <Index>#x1a00</Index><Name>Inputs</Name>
          <Entry><Index>#x6000</Index><SubIndex>1</SubIndex><BitLen>16</BitLen><Name>joint_counts 0 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>2</SubIndex><BitLen>16</BitLen><Name>joint_counts 1 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>3</SubIndex><BitLen>16</BitLen><Name>joint_counts 2 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>4</SubIndex><BitLen>16</BitLen><Name>joint_counts 3 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>5</SubIndex><BitLen>16</BitLen><Name>joint_counts 4 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>6</SubIndex><BitLen>16</BitLen><Name>joint_counts 5 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>7</SubIndex><BitLen>16</BitLen><Name>joint_counts 6 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>8</SubIndex><BitLen>16</BitLen><Name>joint_counts 7 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>9</SubIndex><BitLen>16</BitLen><Name>joint_counts 8 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>10</SubIndex><BitLen>16</BitLen><Name>joint_counts 9 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>11</SubIndex><BitLen>16</BitLen><Name>joint_counts 10 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>12</SubIndex><BitLen>16</BitLen><Name>joint_counts 11 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>13</SubIndex><BitLen>16</BitLen><Name>joint_counts 12 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>14</SubIndex><BitLen>16</BitLen><Name>joint_counts 13 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>15</SubIndex><BitLen>16</BitLen><Name>joint_counts 14 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>16</SubIndex><BitLen>16</BitLen><Name>joint_counts 15 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>17</SubIndex><BitLen>16</BitLen><Name>joint_counts 16 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>18</SubIndex><BitLen>16</BitLen><Name>joint_counts 17 [1 counts]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>1</SubIndex><BitLen>32</BitLen><Name>motor_counts 0 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>2</SubIndex><BitLen>32</BitLen><Name>motor_counts 1 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>3</SubIndex><BitLen>32</BitLen><Name>motor_counts 2 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>4</SubIndex><BitLen>32</BitLen><Name>motor_counts 3 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>5</SubIndex><BitLen>32</BitLen><Name>motor_counts 4 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>6</SubIndex><BitLen>32</BitLen><Name>motor_counts 5 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>7</SubIndex><BitLen>32</BitLen><Name>motor_counts 6 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>8</SubIndex><BitLen>32</BitLen><Name>motor_counts 7 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>9</SubIndex><BitLen>32</BitLen><Name>motor_counts 8 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>10</SubIndex><BitLen>32</BitLen><Name>motor_counts 9 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>11</SubIndex><BitLen>32</BitLen><Name>motor_counts 10 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>12</SubIndex><BitLen>32</BitLen><Name>motor_counts 11 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>13</SubIndex><BitLen>32</BitLen><Name>motor_counts 12 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>14</SubIndex><BitLen>32</BitLen><Name>motor_counts 13 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>15</SubIndex><BitLen>32</BitLen><Name>motor_counts 14 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>16</SubIndex><BitLen>32</BitLen><Name>motor_counts 15 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>17</SubIndex><BitLen>32</BitLen><Name>motor_counts 16 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>18</SubIndex><BitLen>32</BitLen><Name>motor_counts 17 [1 counts]</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>1</SubIndex><BitLen>16</BitLen><Name>drive_status 0 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>2</SubIndex><BitLen>16</BitLen><Name>drive_status 1 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>3</SubIndex><BitLen>16</BitLen><Name>drive_status 2 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>4</SubIndex><BitLen>16</BitLen><Name>drive_status 3 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>5</SubIndex><BitLen>16</BitLen><Name>drive_status 4 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>6</SubIndex><BitLen>16</BitLen><Name>drive_status 5 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>7</SubIndex><BitLen>16</BitLen><Name>drive_status 6 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>8</SubIndex><BitLen>16</BitLen><Name>drive_status 7 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>9</SubIndex><BitLen>16</BitLen><Name>drive_status 8 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>10</SubIndex><BitLen>16</BitLen><Name>drive_status 9 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>11</SubIndex><BitLen>16</BitLen><Name>drive_status 10 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>12</SubIndex><BitLen>16</BitLen><Name>drive_status 11 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>13</SubIndex><BitLen>16</BitLen><Name>drive_status 12 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>14</SubIndex><BitLen>16</BitLen><Name>drive_status 13 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>15</SubIndex><BitLen>16</BitLen><Name>drive_status 14 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>16</SubIndex><BitLen>16</BitLen><Name>drive_status 15 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>17</SubIndex><BitLen>16</BitLen><Name>drive_status 16 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>18</SubIndex><BitLen>16</BitLen><Name>drive_status 17 [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6003</Index><SubIndex>1</SubIndex><BitLen>16</BitLen><Name>status [1 bits]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6004</Index><SubIndex>1</SubIndex><BitLen>16</BitLen><Name>sample [1 samples]</Name><DataType>UINT</DataType></Entry>
        </TxPdo>
        <Eeprom>
          <ByteSize>896</ByteSize>
          <ConfigData>0500000000000000000000000000</ConfigData>
        </Eeprom>
      </Device>
    </Devices>
  </Descriptions>
</EtherCATInfo>
